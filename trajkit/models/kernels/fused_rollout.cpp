// Fused inference roll-outs of ResponseRNN and Social-LSTM: the whole time loop in one call.
//
// At 5 agents a step of these models is about 40 small tensor operations of a few microseconds of call overhead
// each, several times the arithmetic. Here the per-step pointwise work (LSTM gates, attention, embeddings, the
// feedback of predictions, the occupancy grid) runs as plain loops over preallocated buffers, and the matrix
// products go straight to MKL's sgemm. The maths is exactly the torch path's (trajkit/models/response_rnn/net.py and
// social_lstm.py `run`); tests/test_fused.py checks both against each other to 1e-5. No autograd: inference only.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "fused_gemm.h"
#include "fused_math.h"

namespace {

// A grouped layer: row blocks (weight index, first row, end row), and the stacked weights [G, K, N].
// With `bf16`, its products round their inputs to bfloat16 (a bfloat16 copy of the weights, made once).
struct Grouped {
  std::vector<int64_t> g, a, b;
  const float* w;
  int64_t k, n;
  Tensor w16;  // the bfloat16 weights (undefined unless bf16)
  const uint16_t* wb = nullptr;
  Grouped(const Tensor& seg, const Tensor& weight, bool bf16 = false)
      : w(weight.data_ptr<float>()), k(weight.size(1)), n(weight.size(2)) {
    TORCH_CHECK(weight.is_contiguous() && weight.scalar_type() == at::kFloat, "fused: weights must be contiguous float32");
    if (bf16) {
      w16 = weight.to(at::kBFloat16).contiguous();
      wb = reinterpret_cast<const uint16_t*>(w16.data_ptr());
    }
    auto s = seg.contiguous();
    const int64_t* p = s.data_ptr<int64_t>();
    for (int64_t i = 0; i < s.size(0); ++i) {
      g.push_back(p[3 * i]);
      a.push_back(p[3 * i + 1]);
      b.push_back(p[3 * i + 2]);
    }
  }
  // out rows (stride ldo) = x rows (stride ldx, first k columns) @ own block's weight (+ the rows' previous content
  // when accumulate)
  void mm(const float* x, int64_t ldx, float* out, int64_t ldo, bool accumulate = false) const {
    for (size_t i = 0; i < g.size(); ++i) product(x + a[i] * ldx, ldx, i, out + a[i] * ldo, ldo, b[i] - a[i],
                                                  accumulate ? 1.0f : 0.0f);
  }
  // rows of x (stride ldx) @ block i's weight into out (stride ldo), in float32 or bfloat16
  void product(const float* x, int64_t ldx, size_t i, float* out, int64_t ldo, int64_t rows, float beta) const {
    if (wb != nullptr)
      gemm_rows_bf16(x, ldx, wb + g[i] * k * n, k, n, out, ldo, rows, beta);
    else
      gemm_rows(x, ldx, w + g[i] * k * n, k, n, out, ldo, rows, beta);
  }
  // An LSTM layer (n = 4H gates): the gates of at most `block` rows at a time into `gates` [block, n], then those
  // rows' state update (c [R, H]; h at row stride ldh, inside x: each block's h is read by its own product only),
  // so the gates stay in the cache instead of a round trip through memory for the whole layer (at 20 agents x 65
  // candidate paths, 27,000 edge rows: the roll-out about 20% faster). Rows with active[r] false keep their state.
  void mm_lstm(const float* x, int64_t ldx, float* gates, int64_t block, float* c, float* h, int64_t ldh,
               const bool* active) const {
    const int64_t hid = n / 4;
    for (size_t i = 0; i < g.size(); ++i)
      for (int64_t r0 = a[i]; r0 < b[i]; r0 += block) {
        const int64_t rows = std::min(block, b[i] - r0);
        product(x + r0 * ldx, ldx, i, gates, n, rows, 0.0f);
        lstm_rows(gates, c + r0 * hid, h + r0 * ldh, ldh, rows, hid, active == nullptr ? nullptr : active + r0);
      }
  }
};

// Rows per block of `Grouped::mm_lstm`: the gates of 256 edge rows (4 x 128 units) are 512 KiB.
constexpr int64_t LSTM_BLOCK = 256;

// a . b over n floats (kept out of line: inlined, the compiler vectorises the caller's loop over rows instead,
// with gathers)
__attribute__((noinline)) float dot(const float* a, const float* b, int64_t n) {
  float s = 0.0f;
#pragma omp simd reduction(+ : s)
  for (int64_t k = 0; k < n; ++k) s += a[k] * b[k];
  return s;
}

inline void relu_affine2(const float* b, const float* w, float x0, float x1, float* out, int64_t n) {
  // out = relu(b + x0 * w[0, :] + x1 * w[1, :]) for a per-row 2 -> n map w [2, n]
#pragma omp simd
  for (int64_t k = 0; k < n; ++k) out[k] = std::max(b[k] + x0 * w[k] + x1 * w[n + k], 0.0f);
}

// One bivariate-Gaussian draw (or the mean when z is null) from raw outputs r [5].
inline void draw_raw(const float* r, const float* z, float* out) {
  if (z == nullptr) {
    out[0] = r[0];
    out[1] = r[1];
    return;
  }
  const float sx = std::exp(std::min(std::max(r[2], -10.0f), 10.0f)), sy = std::exp(std::min(std::max(r[3], -10.0f), 10.0f));
  const float rho = std::tanh(r[4]);
  out[0] = r[0] + sx * z[0];
  out[1] = r[1] + sy * (rho * z[0] + std::sqrt(std::max(1.0f - rho * rho, 0.0f)) * z[1]);
}

// ResponseRNN: T0 given steps (skipped when `start` holds states and an output), then n_roll roll-out steps.
// weights: w_e [Gb, Ie, 4He], w_n [Gn, In, 4Hn], w_nh [Gn, Inh, E], hd_w [Gn, Hn, 5], att [He, He]
//   (w_e, w_n, w_nh with their bias as an input row: the inputs carry a ones column, see _augment).
// plan: seg_e [Sb, 3], seg_n [Sn, 3], temporal_row [Rn], nbr [Rn, D], hd_b [Rn, 5] (per-row head bias)
//   and the per-row 2 -> E input embeddings ew [Rb, 2, E], eb [Rb, E] (edges), nx_w [Rn, 2, E], nx_b [Rn, E] (nodes)
// given: e_in [T0, Rb, 2] edge inputs, x [T0, Rn, 2] node inputs, act [T0, Rb], act_n [T0, Rn],
//   a_nbr [T0, Rn, D], m_scale [T0, Rn]
// roll: robot [n_roll, B, 2], plus [Rb], minus [Rb] (edge input = z[plus] - z[minus] with
//   z = [nodes now, robots now, nodes before, robots before]), ew_roll [Rb, 2, E] (the roll-out's edge embedding),
//   x_prev [Rn, 2], r_prev [B, 2], vscale [2], noise [n_roll, Rn, 2] (empty: feed back the means), and optionally
//   act_r [n_roll, Rb], a_nbr_r [n_roll, Rn, D], m_scale_r [n_roll, Rn]: each roll-out step's edge activity (the
//   robot's edges follow its per-step presence); without them every roll-out step keeps the last given step's
// start: [], [h_e, c_e, h_n, c_n, out] (the state after the given steps, which are skipped) or [h_e, c_e, h_n, c_n]
//   (the state before the given steps, which run from it)
// bf16: the large products in bfloat16 with float32 sums (planning's reduced-precision option, `ResponseRNN.set_precision`)
// returns raw [T_out, Rn, 5], fed [n_roll, Rn, 2], h_e, c_e, h_n, c_n
std::vector<Tensor> rrnn_rollout(const std::vector<Tensor>& weights, const std::vector<Tensor>& plan,
                                 const std::vector<Tensor>& given, const std::vector<Tensor>& roll,
                                 const std::vector<Tensor>& start, int64_t outputs_from, int64_t n_roll,
                                 bool incremental, bool bf16) {
  at::NoGradGuard no_grad;
  const Tensor &w_e = weights[0], &w_n = weights[1], &w_nh = weights[2], &hd_w = weights[3], &att = weights[4];
  // bf16: the edge and node LSTMs and the node's input map in bfloat16 (nearly all the arithmetic); the attention
  // scores and the output head stay float32
  const Grouped edge(plan[0], w_e, bf16), node(plan[1], w_n, bf16), node_h(plan[1], w_nh, bf16),
      head(plan[1], hd_w);
  const Tensor att_c = att.contiguous();
  const Tensor temporal_row = plan[2].contiguous(), nbr = plan[3].contiguous(), hd_b = plan[4].contiguous();
  const Tensor e_in = given[0].contiguous(), x_in = given[1].contiguous();
  const Tensor eb = plan[6].contiguous(), nx_w = plan[7].contiguous(), nx_b = plan[8].contiguous();
  const float *peb = eb.data_ptr<float>(), *pnw = nx_w.data_ptr<float>(), *pnb = nx_b.data_ptr<float>();
  const Tensor act = given[2].contiguous(), act_n = given[3].contiguous(), a_nbr = given[4].contiguous(),
               m_scale = given[5].contiguous();
  const int64_t t0 = act.size(0), rb = act.size(1), rn = act_n.size(1), d = nbr.size(1);
  const int64_t he = w_e.size(2) / 4, hn = w_n.size(2) / 4, e = w_nh.size(2);
  const int64_t ie = w_e.size(1), in_ = w_n.size(1), inh = w_nh.size(1);
  const auto opt = w_e.options();

  // input buffers: the state h lives inside them, so a step needs no concatenation
  Tensor xe = at::zeros({rb, ie}, opt);  // [emb_e | h_e | 1 | 0...]
  Tensor xnh = at::zeros({rn, inh}, opt);  // [h_temporal | attended | 1 | 0...]
  Tensor xn = at::zeros({rn, in_}, opt);  // [emb_x | emb_h | h_n | 1 | 0...]
  xe.select(1, e + he).fill_(1.0f);
  xnh.select(1, 2 * he).fill_(1.0f);
  xn.select(1, 2 * e + hn).fill_(1.0f);
  Tensor ce = at::zeros({rb, he}, opt), cn = at::zeros({rn, hn}, opt);
  Tensor ge = at::empty({std::min(rb, LSTM_BLOCK), 4 * he}, opt);  // the gates of one block of rows (mm_lstm)
  Tensor gn = at::empty({std::min(rn, LSTM_BLOCK), 4 * hn}, opt), th = at::empty({rn, e}, opt);
  Tensor u = at::empty({rn, he}, opt);
  float *pxe = xe.data_ptr<float>(), *pxnh = xnh.data_ptr<float>(), *pxn = xn.data_ptr<float>();
  float *pce = ce.data_ptr<float>(), *pcn = cn.data_ptr<float>();
  float *pge = ge.data_ptr<float>(), *pgn = gn.data_ptr<float>(), *pth = th.data_ptr<float>(), *pu = u.data_ptr<float>();
  const Tensor xe_h = xe.narrow(1, e, he), xn_h = xn.narrow(1, 2 * e, hn);
  const int64_t* ptr_t = temporal_row.data_ptr<int64_t>();
  const int64_t* pnbr = nbr.data_ptr<int64_t>();

  const bool skip_given = start.size() == 5;
  TORCH_CHECK(start.empty() || start.size() == 4 || skip_given, "rrnn_rollout: start holds 0, 4 or 5 tensors");
  if (!start.empty()) {
    xe_h.copy_(start[0]);
    ce.copy_(start[1]);
    xn_h.copy_(start[2]);
    cn.copy_(start[3]);
  }
  const int64_t n_given_out = skip_given ? 1 : std::max<int64_t>(t0 - outputs_from, 0);
  Tensor raw = at::empty({n_given_out + n_roll, rn, 5}, opt);
  Tensor fed = at::empty({n_roll, rn, 2}, opt);
  int64_t k_out = 0;
  Tensor scratch = at::empty({rn, 5}, opt);  // outputs of given steps before outputs_from
  Tensor last = scratch;  // the latest output (the roll-out feeds it back)
  if (skip_given) {
    raw[0].copy_(start[4]);
    last = raw[k_out++];
  }

  // one step with the edge activity a_e [Rb], node activity a_n [Rn], active neighbours a_v [Rn, D] and their
  // counts ms [Rn]
  auto step_with = [&](const bool* a_e, const bool* a_n, const bool* a_v, const float* ms, Tensor o) {
    edge.mm_lstm(pxe, ie, pge, LSTM_BLOCK, pce, pxe + e, ie, a_e);
    // attention of every node over its active outgoing spatial edges, scores scaled by m / sqrt(d_e)
    for (int64_t v = 0; v < rn; ++v) std::copy_n(pxe + ptr_t[v] * ie + e, he, pxnh + v * inh);
    gemm_rows(pxnh, inh, att_c.data_ptr<float>(), he, he, pu, he, rn, 0.0f);
    at::parallel_for(0, rn, 16, [&](int64_t lo, int64_t hi) {
      std::vector<float> w(d);
      for (int64_t v = lo; v < hi; ++v) {
        float* out = pxnh + v * inh + he;
        std::fill_n(out, he, 0.0f);
        float mx = -INFINITY;
        for (int64_t j = 0; j < d; ++j) {
          if (!a_v[v * d + j]) continue;
          w[j] = dot(pxe + pnbr[v * d + j] * ie + e, pu + v * he, he) * ms[v];
          mx = std::max(mx, w[j]);
        }
        if (mx == -INFINITY) continue;  // no active neighbour: nothing attended
        float tot = 0.0f;
        for (int64_t j = 0; j < d; ++j)
          if (a_v[v * d + j]) tot += (w[j] = std::exp(w[j] - mx));
        for (int64_t j = 0; j < d; ++j) {
          if (!a_v[v * d + j]) continue;
          const float* hv = pxe + pnbr[v * d + j] * ie + e;
          const float wj = w[j] / tot;
#pragma omp simd
          for (int64_t k = 0; k < he; ++k) out[k] += wj * hv[k];
        }
      }
    });
    node_h.mm(pxnh, inh, pth, e);
    for (int64_t v = 0; v < rn; ++v)
      for (int64_t k = 0; k < e; ++k) pxn[v * in_ + e + k] = std::max(pth[v * e + k], 0.0f);
    node.mm_lstm(pxn, in_, pgn, LSTM_BLOCK, pcn, pxn + 2 * e, in_, a_n);
    float* po = o.data_ptr<float>();
    std::copy_n(hd_b.data_ptr<float>(), rn * 5, po);
    head.mm(pxn + 2 * e, in_, po, 5, true);
    last = o;
  };
  auto step = [&](int64_t t, Tensor o) {  // given step t's activity
    step_with(act.data_ptr<bool>() + t * rb, act_n.data_ptr<bool>() + t * rn, a_nbr.data_ptr<bool>() + t * rn * d,
              m_scale.data_ptr<float>() + t * rn, o);
  };

  if (!skip_given) {
    const Tensor ew = plan[5].contiguous();
    const float *pe = e_in.data_ptr<float>(), *px = x_in.data_ptr<float>(), *pew = ew.data_ptr<float>();
    for (int64_t t = 0; t < t0; ++t) {
      each_row(rb, 256, [&](int64_t q) {
        const float* z = pe + (t * rb + q) * 2;
        relu_affine2(peb + q * e, pew + q * 2 * e, z[0], z[1], pxe + q * ie, e);
      });
      for (int64_t v = 0; v < rn; ++v) {
        const float* z = px + (t * rn + v) * 2;
        relu_affine2(pnb + v * e, pnw + v * 2 * e, z[0], z[1], pxn + v * in_, e);
      }
      step(t, t >= outputs_from ? raw[k_out++] : scratch);
    }
  }
  if (n_roll > 0) {
    const Tensor robot = roll[0].contiguous(), plus = roll[1].contiguous(), minus = roll[2].contiguous();
    const Tensor ew = roll[3].contiguous(), vs = roll[6].contiguous(), noise = roll[7].contiguous();
    const int64_t nb = robot.size(1), width = rn + nb;
    std::vector<float> z(4 * width);
    std::copy_n(roll[4].contiguous().data_ptr<float>(), 2 * rn, z.data() + 2 * width);  // nodes before
    std::copy_n(roll[5].contiguous().data_ptr<float>(), 2 * nb, z.data() + 2 * (width + rn));  // robots before
    const int64_t *pp = plus.data_ptr<int64_t>(), *pm = minus.data_ptr<int64_t>();
    const float *pew = ew.data_ptr<float>(), *pv = vs.data_ptr<float>(), *pr = robot.data_ptr<float>();
    const bool sample = noise.numel() > 0;
    const bool per_step = roll.size() > 8;
    TORCH_CHECK(roll.size() == 8 || roll.size() == 11, "rrnn_rollout: roll holds 8 or 11 tensors");
    const Tensor act_r = per_step ? roll[8].contiguous() : act, a_nbr_r = per_step ? roll[9].contiguous() : a_nbr,
                 ms_r = per_step ? roll[10].contiguous() : m_scale;
    TORCH_CHECK(!per_step || (act_r.size(0) == n_roll && act_r.size(1) == rb && a_nbr_r.size(0) == n_roll &&
                              a_nbr_r.size(1) == rn && a_nbr_r.size(2) == d && ms_r.size(0) == n_roll &&
                              ms_r.size(1) == rn),
                "rrnn_rollout: per-step roll-out activity of the wrong shape");
    const float* pz = sample ? noise.data_ptr<float>() : nullptr;
    float* pfed = fed.data_ptr<float>();
    for (int64_t r = 0; r < n_roll; ++r) {
      const float* out = last.data_ptr<float>();
      for (int64_t v = 0; v < rn; ++v) {
        float mu[2];
        draw_raw(out + 5 * v, sample ? pz + (r * rn + v) * 2 : nullptr, mu);
        float* nw = z.data() + 2 * v;
        const float* xp = z.data() + 2 * (width + v);
        nw[0] = incremental ? xp[0] + mu[0] * pv[0] : mu[0];
        nw[1] = incremental ? xp[1] + mu[1] * pv[1] : mu[1];
        pfed[(r * rn + v) * 2] = nw[0];
        pfed[(r * rn + v) * 2 + 1] = nw[1];
        relu_affine2(pnb + v * e, pnw + v * 2 * e, nw[0], nw[1], pxn + v * in_, e);
      }
      std::copy_n(pr + r * nb * 2, 2 * nb, z.data() + 2 * rn);
      each_row(rb, 256, [&](int64_t q) {
        const float* zp = z.data() + 2 * pp[q];
        const float* zm = z.data() + 2 * pm[q];
        relu_affine2(peb + q * e, pew + q * 2 * e, zp[0] - zm[0], zp[1] - zm[1], pxe + q * ie, e);
      });
      if (per_step)
        step_with(act_r.data_ptr<bool>() + r * rb, act_n.data_ptr<bool>() + (t0 - 1) * rn,
                  a_nbr_r.data_ptr<bool>() + r * rn * d, ms_r.data_ptr<float>() + r * rn, raw[k_out++]);
      else
        step(t0 - 1, raw[k_out++]);
      std::copy_n(z.data(), 2 * width, z.data() + 2 * width);  // now -> before
    }
  }
  return {raw, fed, xe_h.contiguous(), ce, xn_h.contiguous(), cn};
}


// The occupancy-grid cell of offset (dx, dy) in a G x G grid of `scale` = G / extent cells per metre, or -1 outside;
// the same float operations as trajkit.models.social_lstm.grid_cells (the volatile keeps the product rounded, as
// torch's separate multiply and add do, so that no fused multiply-add moves a boundary case to another cell).
inline int64_t grid_cell(float dx, float dy, float scale, float half, int64_t grid) {
  volatile float tx = dx * scale, ty = dy * scale;
  const float cx = std::floor(tx + half), cy = std::floor(ty + half);
  if (cx < 0.0f || cy < 0.0f || cx > grid - 1 || cy > grid - 1) return -1;
  return static_cast<int64_t>(cx) * grid + static_cast<int64_t>(cy);
}

// Social-LSTM: T0 given steps, then n_roll roll-out steps fed back with the predicted means (or draws).
// Rows r = b * N + i (B windows of N agents).
// weights: w [K, 4H] (rows: embedding E, social embedding D, hidden H, bias, zero padding; gates i, f, o, g),
//   w_pool [H, C * D] (the social embedding, per cell), b_pool [D], head_w [H, 5], head_b [5],
//   emb_w [2, E], emb_b [E] (standardised positions), emb_w_m [2, E], emb_b_m [E] (metres, the roll-out)
// given: pos [T0, R, 2] standardised, pos_m [T0, R, 2] metres, active [T0, R]
// roll: roll_active [R], unit [2] (metres per velocity unit), noise [n_roll, R, 2] (empty: the means)
// returns raw [T_out, R, 5] (velocity units) and fed [n_roll, R, 2] (metres)
std::vector<Tensor> slstm_rollout(const std::vector<Tensor>& weights, const std::vector<Tensor>& given,
                                  const std::vector<Tensor>& roll, int64_t n_agents, int64_t grid, double extent,
                                  int64_t outputs_from, int64_t n_roll) {
  at::NoGradGuard no_grad;
  std::vector<Tensor> w_;
  for (const auto& t : weights) w_.push_back(t.contiguous());
  const Tensor pos = given[0].contiguous(), pos_m = given[1].contiguous(), active = given[2].contiguous();
  const int64_t t0 = pos.size(0), rows = pos.size(1), n = n_agents, nb = rows / std::max<int64_t>(n, 1);
  const int64_t hid = w_[3].size(0), cd = w_[1].size(1), d = w_[2].numel(), k = w_[0].size(0), e = w_[5].size(1);
  const auto opt = w_[0].options();
  // X = [emb | soc | h | 1 | 0...]
  Tensor x = at::zeros({rows, k}, opt), cst = at::zeros({rows, hid}, opt);
  Tensor gates = at::empty({rows, 4 * hid}, opt), proj = at::empty({rows, cd}, opt);
  Tensor raw = at::empty({std::max<int64_t>(t0 - outputs_from, 0) + n_roll, rows, 5}, opt);
  Tensor fed = at::empty({n_roll, rows, 2}, opt), scratch = at::empty({rows, 5}, opt);
  x.select(1, e + d + hid).fill_(1.0f);
  float *px = x.data_ptr<float>(), *pc = cst.data_ptr<float>(), *pg = gates.data_ptr<float>(),
        *pp = proj.data_ptr<float>();
  const float *pw = w_[0].data_ptr<float>(), *pwp = w_[1].data_ptr<float>(), *pbp = w_[2].data_ptr<float>(),
              *phw = w_[3].data_ptr<float>(), *phb = w_[4].data_ptr<float>();
  const float scale = static_cast<float>(grid / extent), half = static_cast<float>(grid / 2.0);
  float* last = scratch.data_ptr<float>();

  // one step from the positions xm [R, 2] (metres) and the rows' activity (null: all active; pairs need both)
  auto step = [&](const float* xm, const bool* act, float* out) {
    gemm_rows(px + e + d, k, pwp, hid, cd, pp, cd, rows, 0.0f);  // every agent's per-cell projection
    at::parallel_for(0, nb, 4, [&](int64_t lo, int64_t hi) {
      std::vector<float> acc(d);
      for (int64_t b = lo; b < hi; ++b) {
        for (int64_t i = 0; i < n; ++i) {
          const int64_t ri = b * n + i;
          std::copy_n(pbp, d, acc.data());
          if (act == nullptr || act[ri]) {
            for (int64_t j = 0; j < n; ++j) {
              const int64_t rj = b * n + j;
              if (j == i || (act != nullptr && !act[rj])) continue;
              const int64_t cc = grid_cell(xm[2 * rj] - xm[2 * ri], xm[2 * rj + 1] - xm[2 * ri + 1], scale, half, grid);
              if (cc < 0) continue;
              const float* pj = pp + rj * cd + cc * d;
#pragma omp simd
              for (int64_t q = 0; q < d; ++q) acc[q] += pj[q];
            }
          }
          float* soc = px + ri * k + e;
          for (int64_t q = 0; q < d; ++q) soc[q] = std::max(acc[q], 0.0f);
        }
      }
    });
    gemm_rows(px, k, pw, k, 4 * hid, pg, 4 * hid, rows, 0.0f);
    lstm_rows(pg, pc, px + e + d, k, rows, hid, act);
    for (int64_t r = 0; r < rows; ++r) std::copy_n(phb, 5, out + 5 * r);
    gemm_rows(px + e + d, k, phw, hid, 5, out, 5, rows, 1.0f);
    last = out;
  };

  const float *pe_w = w_[5].data_ptr<float>(), *pe_b = w_[6].data_ptr<float>();
  const float *ppos = pos.data_ptr<float>(), *ppm = pos_m.data_ptr<float>();
  const bool* pa = active.data_ptr<bool>();
  int64_t k_out = 0;
  for (int64_t t = 0; t < t0; ++t) {
    for (int64_t r = 0; r < rows; ++r) {
      const float* z = ppos + (t * rows + r) * 2;
      relu_affine2(pe_b, pe_w, z[0], z[1], px + r * k, e);
    }
    const bool all = std::all_of(pa + t * rows, pa + (t + 1) * rows, [](bool a) { return a; });
    float* out = t >= outputs_from ? raw[k_out++].data_ptr<float>() : scratch.data_ptr<float>();
    step(ppm + t * rows * 2, all ? nullptr : pa + t * rows, out);
  }
  if (n_roll > 0) {
    const Tensor ra = roll[0].contiguous(), unit = roll[1].contiguous(), noise = roll[2].contiguous();
    const bool* pra = ra.data_ptr<bool>();
    const bool all = std::all_of(pra, pra + rows, [](bool a) { return a; });
    const float *pu = unit.data_ptr<float>(), *pmw = w_[7].data_ptr<float>(), *pmb = w_[8].data_ptr<float>();
    const bool sample = noise.numel() > 0;
    std::vector<float> xm(ppm + (t0 - 1) * rows * 2, ppm + t0 * rows * 2);
    float* pf = fed.data_ptr<float>();
    for (int64_t s = 0; s < n_roll; ++s) {
      for (int64_t r = 0; r < rows; ++r) {
        float mu[2];
        draw_raw(last + 5 * r, sample ? noise.data_ptr<float>() + (s * rows + r) * 2 : nullptr, mu);
        xm[2 * r] += mu[0] * pu[0];
        xm[2 * r + 1] += mu[1] * pu[1];
        pf[(s * rows + r) * 2] = xm[2 * r];
        pf[(s * rows + r) * 2 + 1] = xm[2 * r + 1];
        relu_affine2(pmb, pmw, xm[2 * r], xm[2 * r + 1], px + r * k, e);
      }
      step(xm.data(), all ? nullptr : pra, raw[k_out++].data_ptr<float>());
    }
  }
  return {raw, fed};
}


// One LSTM cell update with its own backward (training): the four gate activations, the state update and what the
// backward pass needs in one pass over the rows, instead of a dozen pointwise tensors and a split.
// forward: gates [R, 4H] (pre-activation, order i, f, o, g), c [R, H] -> h, c_new, act [R, 4H] (activated gates),
// tanh(c_new) [R, H].
std::vector<Tensor> lstm_cell_forward(const Tensor& gates_, const Tensor& c_) {
  at::NoGradGuard no_grad;
  const Tensor gates = gates_.contiguous(), c = c_.contiguous();
  const int64_t rows = c.size(0), hid = c.size(1);
  Tensor act = at::empty_like(gates), h = at::empty_like(c), cn = at::empty_like(c), tc = at::empty_like(c);
  const float *pg = gates.data_ptr<float>(), *pc = c.data_ptr<float>();
  float *pa = act.data_ptr<float>(), *ph = h.data_ptr<float>(), *pcn = cn.data_ptr<float>(), *pt = tc.data_ptr<float>();
  each_row(rows, 64, [&](int64_t r) {
    const float* g = pg + r * 4 * hid;
    float* a = pa + r * 4 * hid;
#pragma omp simd
    for (int64_t k = 0; k < hid; ++k) {
      const Cell u = lstm_cell(g, pc[r * hid + k], hid, k);
      a[k] = u.i;
      a[hid + k] = u.f;
      a[2 * hid + k] = u.o;
      a[3 * hid + k] = u.g;
      pcn[r * hid + k] = u.c;
      pt[r * hid + k] = u.t;
      ph[r * hid + k] = u.o * u.t;
    }
  });
  return {h, cn, act, tc};
}

// backward: the gradients of h and c_new [R, H], and what forward saved -> gradients of gates [R, 4H] and c [R, H].
std::vector<Tensor> lstm_cell_backward(const Tensor& grad_h_, const Tensor& grad_c_, const Tensor& act_,
                                       const Tensor& c_, const Tensor& tc_) {
  at::NoGradGuard no_grad;
  const Tensor gh = grad_h_.contiguous(), gc = grad_c_.contiguous(), act = act_.contiguous(), c = c_.contiguous(),
               tc = tc_.contiguous();
  const int64_t rows = c.size(0), hid = c.size(1);
  Tensor dg = at::empty_like(act), dc = at::empty_like(c);
  const float *pgh = gh.data_ptr<float>(), *pgc = gc.data_ptr<float>(), *pa = act.data_ptr<float>(),
              *pc = c.data_ptr<float>(), *pt = tc.data_ptr<float>();
  float *pdg = dg.data_ptr<float>(), *pdc = dc.data_ptr<float>();
  each_row(rows, 64, [&](int64_t r) {
    const float* a = pa + r * 4 * hid;
    float* d = pdg + r * 4 * hid;
#pragma omp simd
    for (int64_t k = 0; k < hid; ++k) {
      const int64_t q = r * hid + k;
      const float i = a[k], f = a[hid + k], o = a[2 * hid + k], gg = a[3 * hid + k], t = pt[q];
      const float dcn = pgc[q] + pgh[q] * o * (1.0f - t * t);
      d[k] = dcn * gg * i * (1.0f - i);
      d[hid + k] = dcn * pc[q] * f * (1.0f - f);
      d[2 * hid + k] = pgh[q] * t * o * (1.0f - o);
      d[3 * hid + k] = dcn * i * (1.0f - gg * gg);
      pdc[q] = dcn * f;
    }
  });
  return {dg, dc};
}

}  // namespace

bool bf16_available() { return bf16_gemm_available(); }

TORCH_LIBRARY(trajkit, m) {
  m.def("bf16_available() -> bool", &bf16_available);
  m.def(
      "rrnn_rollout(Tensor[] weights, Tensor[] plan, Tensor[] given, Tensor[] roll, Tensor[] start, "
      "int outputs_from, int n_roll, bool incremental, bool bf16=False) -> Tensor[]",
      &rrnn_rollout);
  m.def(
      "slstm_rollout(Tensor[] weights, Tensor[] given, Tensor[] roll, int n_agents, int grid, float extent, "
      "int outputs_from, int n_roll) -> Tensor[]",
      &slstm_rollout);
  m.def("lstm_cell_forward(Tensor gates, Tensor c) -> Tensor[]", &lstm_cell_forward);
  m.def("lstm_cell_backward(Tensor grad_h, Tensor grad_c, Tensor act, Tensor c, Tensor tanh_c) -> Tensor[]",
        &lstm_cell_backward);
}
