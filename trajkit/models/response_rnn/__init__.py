"""ResponseRNN (Eiffert & Sukkarieh): a structural RNN over a spatio-temporal graph with attention, whose input
includes the robot's next planned position, so it predicts how agents respond to the robot's motion.

Graph per window: a node per non-controlled agent; spatial edges v -> w between every pair of non-controlled agents
(both directions) and v -> robot; a temporal edge per node. Parameters are shared by type: one node RNN per agent
type, one edge RNN per ordered type pair (the controlled agent is its own type, `robot`), one temporal edge RNN per
agent type. All edges of all type pairs of the whole batch go through one grouped LSTM call per time step
(trajkit.models.kernels.grouped); attention is a masked batched operation; the only Python loop is over time steps.

Conventions (documented in zoo/response_rnn_*.md):
- Positions are standardised with the training table's statistics; the Prediction is in metres.
- Node features x_v^t: the standardised position. The robot's node feature at step t is its next planned position
  R^{t+1}, during observation and prediction alike.
- Spatial edge input: x_w^t - x_v^t; temporal edge input: x_v^t - x_v^{t-1} (zero when the node was absent at t-1).
- A node/edge is active at step t when its agents are present (and, with `radius`, closer than `radius` metres;
  `radius_robot = false` exempts the edges to the robot); an inactive one keeps its state (states start at zero).
  During prediction the nodes and edges active at the last observed step persist (the paper), except the edges to
  the robot, whose plan is known per step: on where the robot is present at that step (`Batch.robot_mask`), off
  where it is absent (before it arrives or after it leaves), never fed a made-up position.
- Agent types never seen in training use the node/edge RNNs of `fallback_type` (the most frequent training type).

Modules: `graph` (the graph of a batch and the network's inputs), `net` (the network), `model` (roll-outs, loss and
the zoo classes RRNNVel and RRNNPos).
"""

from trajkit.models.response_rnn.model import RRNNPos, RRNNVel

__all__ = ["RRNNPos", "RRNNVel"]
