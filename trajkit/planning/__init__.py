"""Planning: candidate robot paths (`paths`: named families and files; `lattice`: turn rate x speed arcs), their
scoring by a model's predicted responses (`scoring`) and the receding-horizon planner of the closed loop (`loop`).
Between models and eval: it reads models and tables, never a simulator (the herd episodes are app's)."""
