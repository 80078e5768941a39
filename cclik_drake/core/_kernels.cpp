// Compiled kernels of the per-step math (built by `pip install`, see setup.py).
//
// Each function computes exactly what a numpy function of cclik_drake.core computes (the
// reference implementation, which the tests compare it with); only the floating-point
// summation order differs. Python wrappers: cclik_drake/core/kernels.py.
//
// - world_kinematics: the descriptor and witness-point Jacobians from the joint axes
//   (core/joint_axes.py, docs/method.md (M2)-(M3)) and the pair distance gradients
//   n̂_BAᵀ (J_a − J_b) (M14) from the body poses and Drake's raw witness data
//   (systems/robot_kinematics.py: RobotKinematics.evaluate).
// - body_poses: forward kinematics of a tree of 1-DOF joints (what Drake's
//   MultibodyPlant body-poses output gives; compared with it in the tests).
// - build_qp: the constrained_qp problem (core/constrained_qp.py: build_qp).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

namespace py = pybind11;

namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;
using Index = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

void require(bool ok, const char* what) {
  if (!ok) throw std::invalid_argument(what);
}

// out = X[0:3, :] * (v, w) for a 4x4 row-major homogeneous transform X.
inline void transform(const double* X, const double* v, double w, double* out) {
  for (int i = 0; i < 3; ++i) {
    out[i] = X[4 * i] * v[0] + X[4 * i + 1] * v[1] + X[4 * i + 2] * v[2] + X[4 * i + 3] * w;
  }
}

// Translational Jacobian (3 x nv, row-major, into J) of world point p on body `body`:
// column j is support[body, j] * (prismatic ? a_j : a_j x (p - o_j)).
inline void point_jacobian(const double* p, std::int64_t body, std::int64_t nv,
                           const double* a, const double* o, const std::int64_t* prismatic,
                           const double* support, double* J) {
  const double* s = support + body * nv;
  for (std::int64_t j = 0; j < nv; ++j) {
    const double* aj = a + 3 * j;
    double c0, c1, c2;
    if (prismatic[j]) {
      c0 = aj[0];
      c1 = aj[1];
      c2 = aj[2];
    } else {
      const double r0 = p[0] - o[3 * j], r1 = p[1] - o[3 * j + 1], r2 = p[2] - o[3 * j + 2];
      c0 = aj[1] * r2 - aj[2] * r1;
      c1 = aj[2] * r0 - aj[0] * r2;
      c2 = aj[0] * r1 - aj[1] * r0;
    }
    J[j] = s[j] * c0;
    J[nv + j] = s[j] * c1;
    J[2 * nv + j] = s[j] * c2;
  }
}

// See the module comment. Shapes: X_WB (nb, 4, 4); local (2 nv + nt, 4) joint axes (w = 0),
// axis points and descriptor points (w = 1) in their bodies; local_body (2 nv + nt,);
// prismatic (nv,); support (nb, nv); task_body (nt,); side_body (2 np,) and side_X_BG
// (2 np, 4, 4) per pair side (rows 0..np-1 side A, np..2np-1 side B); per close pair i:
// active[i] (pair index), swapped[i] (Drake's A is the model's B), p_ACa[i] (Drake's
// witness point on its geometry A, in that geometry's frame), nhat[i] (Drake's normal,
// B to A) and distance[i].
py::tuple world_kinematics(const Array& X_WB, const Array& local, const Index& local_body,
                           const Index& prismatic, const Array& support,
                           const Index& task_body, const Index& side_body,
                           const Array& side_X_BG, const Index& active, const Index& swapped,
                           const Array& p_ACa, const Array& nhat, const Array& distance) {
  const std::int64_t nb = X_WB.shape(0);
  const std::int64_t nv = prismatic.shape(0);
  const std::int64_t nt = task_body.shape(0);
  const std::int64_t num_sides = side_body.shape(0);
  const std::int64_t num_pairs = num_sides / 2;
  const std::int64_t k = active.shape(0);
  require(X_WB.ndim() == 3 && X_WB.shape(1) == 4 && X_WB.shape(2) == 4, "X_WB: (nb, 4, 4)");
  require(local.ndim() == 2 && local.shape(0) == 2 * nv + nt && local.shape(1) == 4,
          "local: (2 nv + nt, 4)");
  require(local_body.shape(0) == 2 * nv + nt, "local_body: (2 nv + nt,)");
  require(support.ndim() == 2 && support.shape(0) == nb && support.shape(1) == nv,
          "support: (nb, nv)");
  require(side_X_BG.ndim() == 3 && side_X_BG.shape(0) == num_sides, "side_X_BG: (2 np, 4, 4)");
  require(swapped.shape(0) == k && distance.shape(0) == k, "swapped, distance: (k,)");
  require(p_ACa.ndim() == 2 && p_ACa.shape(0) == k && p_ACa.shape(1) == 3, "p_ACa: (k, 3)");
  require(nhat.ndim() == 2 && nhat.shape(0) == k && nhat.shape(1) == 3, "nhat: (k, 3)");
  const double* X = X_WB.data();
  const double* L = local.data();
  const std::int64_t* lb = local_body.data();
  for (std::int64_t r = 0; r < 2 * nv + nt; ++r) {
    require(lb[r] >= 0 && lb[r] < nb, "local_body: body index out of range");
  }
  for (std::int64_t t = 0; t < nt; ++t) {
    require(task_body.data()[t] >= 0 && task_body.data()[t] < nb, "task_body: out of range");
  }
  for (std::int64_t i = 0; i < k; ++i) {
    require(active.data()[i] >= 0 && active.data()[i] < num_pairs, "active: out of range");
  }
  for (std::int64_t s = 0; s < num_sides; ++s) {
    require(side_body.data()[s] >= 0 && side_body.data()[s] < nb, "side_body: out of range");
  }
  // World joint axes a (nv, 3), axis points o (nv, 3) and descriptor positions.
  std::vector<double> a(3 * nv), o(3 * nv);
  Array p_task({nt, std::int64_t{3}});
  double* pt = p_task.mutable_data();
  for (std::int64_t j = 0; j < nv; ++j) {
    transform(X + 16 * lb[j], L + 4 * j, L[4 * j + 3], &a[3 * j]);
    transform(X + 16 * lb[nv + j], L + 4 * (nv + j), L[4 * (nv + j) + 3], &o[3 * j]);
  }
  for (std::int64_t t = 0; t < nt; ++t) {
    const std::int64_t r = 2 * nv + t;
    transform(X + 16 * lb[r], L + 4 * r, L[4 * r + 3], pt + 3 * t);
  }
  const std::int64_t* prism = prismatic.data();
  const double* sup = support.data();
  Array J_task({3 * nt, nv});
  double* Jt = J_task.mutable_data();
  for (std::int64_t t = 0; t < nt; ++t) {
    point_jacobian(pt + 3 * t, task_body.data()[t], nv, a.data(), o.data(), prism, sup,
                   Jt + 3 * nv * t);
  }
  // Witness points in the model's (A, B) order, their Jacobians and the gradients.
  Array p_WCa({k, std::int64_t{3}}), p_WCb({k, std::int64_t{3}}), n_BA({k, std::int64_t{3}});
  Array J_a({k, std::int64_t{3}, nv}), J_b({k, std::int64_t{3}, nv}), gradient({k, nv});
  double* pa = p_WCa.mutable_data();
  double* pb = p_WCb.mutable_data();
  double* nm = n_BA.mutable_data();
  double* Ja = J_a.mutable_data();
  double* Jb = J_b.mutable_data();
  double* g = gradient.mutable_data();
  const std::int64_t* sb = side_body.data();
  const double* XBG = side_X_BG.data();
  for (std::int64_t i = 0; i < k; ++i) {
    const std::int64_t pair = active.data()[i];
    const bool swap = swapped.data()[i] != 0;
    const std::int64_t drake_a = pair + (swap ? num_pairs : 0);  // side row of Drake's A
    double p_B[3], p_drake_a[3], p_drake_b[3];
    transform(XBG + 16 * drake_a, p_ACa.data() + 3 * i, 1.0, p_B);
    transform(X + 16 * sb[drake_a], p_B, 1.0, p_drake_a);
    const double* n = nhat.data() + 3 * i;
    const double d = distance.data()[i];
    for (int c = 0; c < 3; ++c) p_drake_b[c] = p_drake_a[c] - d * n[c];
    const double sign = swap ? -1.0 : 1.0;
    for (int c = 0; c < 3; ++c) {
      pa[3 * i + c] = swap ? p_drake_b[c] : p_drake_a[c];
      pb[3 * i + c] = swap ? p_drake_a[c] : p_drake_b[c];
      nm[3 * i + c] = sign * n[c];
    }
    double* Jai = Ja + 3 * nv * i;
    double* Jbi = Jb + 3 * nv * i;
    point_jacobian(pa + 3 * i, sb[pair], nv, a.data(), o.data(), prism, sup, Jai);
    point_jacobian(pb + 3 * i, sb[pair + num_pairs], nv, a.data(), o.data(), prism, sup, Jbi);
    for (std::int64_t j = 0; j < nv; ++j) {
      g[nv * i + j] = nm[3 * i] * (Jai[j] - Jbi[j]) +
                      nm[3 * i + 1] * (Jai[nv + j] - Jbi[nv + j]) +
                      nm[3 * i + 2] * (Jai[2 * nv + j] - Jbi[2 * nv + j]);
    }
  }
  return py::make_tuple(p_task, J_task, p_WCa, p_WCb, n_BA, J_a, J_b, gradient);
}

// Forward kinematics of a tree of welded, revolute and prismatic joints: the world pose
// X_WB (nb, 4, 4) of every body. order (nb - 1,): child bodies, parents before children;
// for body b: parent[b], X_PF[b] (the joint frame F on the parent, in the parent's frame),
// X_MC[b] (the child's frame in the joint's child frame M), kind[b] (0 weld, with the weld
// folded into X_PF; 1 revolute; 2 prismatic), q_index[b] and axis[b] (unit, in F).
// X_WB[world] = I; X_WB[b] = X_WB[parent] X_PF X_FM(q) X_MC.
Array body_poses(const Array& q, const Index& order, const Index& parent, const Array& X_PF,
                 const Array& X_MC, const Index& kind, const Index& q_index,
                 const Array& axis) {
  const std::int64_t nb = parent.shape(0);
  require(X_PF.ndim() == 3 && X_PF.shape(0) == nb && X_MC.ndim() == 3 && X_MC.shape(0) == nb,
          "X_PF, X_MC: (nb, 4, 4)");
  require(kind.shape(0) == nb && q_index.shape(0) == nb && axis.ndim() == 2 &&
              axis.shape(0) == nb, "kind, q_index, axis: per body");
  const std::int64_t nq = q.shape(0);
  Array out({nb, std::int64_t{4}, std::int64_t{4}});
  double* X = out.mutable_data();
  std::fill(X, X + 16 * nb, 0.0);
  for (std::int64_t b = 0; b < nb; ++b) {
    for (int i = 0; i < 4; ++i) X[16 * b + 5 * i] = 1.0;
  }
  const double* qd = q.data();
  for (std::int64_t r = 0; r < order.shape(0); ++r) {
    const std::int64_t b = order.data()[r];
    const std::int64_t p = parent.data()[b];
    require(b >= 0 && b < nb && p >= 0 && p < nb, "body_poses: body index out of range");
    double M[16];  // X_FM X_MC
    const double* C = X_MC.data() + 16 * b;
    const std::int64_t k = kind.data()[b];
    if (k == 0) {
      std::copy(C, C + 16, M);
    } else {
      const std::int64_t iq = q_index.data()[b];
      require(iq >= 0 && iq < nq, "body_poses: q_index out of range");
      const double* a = axis.data() + 3 * b;
      double F[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
      if (k == 1) {  // rotation by q about a (Rodrigues)
        const double c = std::cos(qd[iq]), s = std::sin(qd[iq]), t = 1.0 - c;
        F[0] = c + t * a[0] * a[0];
        F[1] = t * a[0] * a[1] - s * a[2];
        F[2] = t * a[0] * a[2] + s * a[1];
        F[4] = t * a[0] * a[1] + s * a[2];
        F[5] = c + t * a[1] * a[1];
        F[6] = t * a[1] * a[2] - s * a[0];
        F[8] = t * a[0] * a[2] - s * a[1];
        F[9] = t * a[1] * a[2] + s * a[0];
        F[10] = c + t * a[2] * a[2];
      } else {  // translation by q along a
        F[3] = qd[iq] * a[0];
        F[7] = qd[iq] * a[1];
        F[11] = qd[iq] * a[2];
      }
      for (int i = 0; i < 4; ++i) {
        for (int j = 0; j < 4; ++j) {
          M[4 * i + j] = F[4 * i] * C[j] + F[4 * i + 1] * C[4 + j] + F[4 * i + 2] * C[8 + j] +
                         F[4 * i + 3] * C[12 + j];
        }
      }
    }
    const double* P = X + 16 * p;
    const double* PF = X_PF.data() + 16 * b;
    double T[16];  // X_WP X_PF
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) {
        T[4 * i + j] = P[4 * i] * PF[j] + P[4 * i + 1] * PF[4 + j] + P[4 * i + 2] * PF[8 + j] +
                       P[4 * i + 3] * PF[12 + j];
      }
    }
    double* B = X + 16 * b;
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) {
        B[4 * i + j] = T[4 * i] * M[j] + T[4 * i + 1] * M[4 + j] + T[4 * i + 2] * M[8 + j] +
                       T[4 * i + 3] * M[12 + j];
      }
    }
  }
  return out;
}

// Cholesky factor (lower, in place, row-major n x n); false if not positive definite.
bool cholesky(std::vector<double>& A, std::int64_t n) {
  for (std::int64_t j = 0; j < n; ++j) {
    double s = A[n * j + j];
    for (std::int64_t l = 0; l < j; ++l) s -= A[n * j + l] * A[n * j + l];
    if (!(s > 0.0)) return false;  // also false for NaN
    const double root = std::sqrt(s);
    A[n * j + j] = root;
    for (std::int64_t i = j + 1; i < n; ++i) {
      double t = A[n * i + j];
      for (std::int64_t l = 0; l < j; ++l) t -= A[n * i + l] * A[n * j + l];
      A[n * i + j] = t / root;
    }
  }
  return true;
}

// The constrained_qp problem; see core/constrained_qp.py:build_qp for the math and the
// argument meanings. qdot_max is empty for no speed limit. Returns
// (ok, H, f, A, lower, upper); ok is false when JᵀJ + εI is not positive definite.
py::tuple build_qp(const Array& J, const Array& v, const Array& q, const Array& q_min,
                   const Array& q_max, const Array& q_nominal, const Array& qdot_prev,
                   const Array& qdot_max, const Array& pair_distance,
                   const Array& pair_gradient, double damping, double smoothing,
                   double posture_gain, double posture_weight, double null_space_threshold,
                   double joint_limit_rate, double safety_distance, double influence_distance,
                   double collision_rate, double collision_deceleration, double dt) {
  require(J.ndim() == 2, "J: (m, n)");
  const std::int64_t m = J.shape(0);
  const std::int64_t n = J.shape(1);
  require(v.shape(0) == m, "v: (m,)");
  for (const Array* x : {&q, &q_min, &q_max, &q_nominal, &qdot_prev}) {
    require(x->ndim() == 1 && x->shape(0) == n, "q, q_min, q_max, q_nominal, qdot_prev: (n,)");
  }
  const bool speed_limit = qdot_max.size() > 0;
  require(!speed_limit || qdot_max.shape(0) == n, "qdot_max: (n,) or empty");
  const std::int64_t kp = pair_distance.shape(0);
  require(pair_gradient.size() == kp * n, "pair_gradient: (k, n)");
  const double* Jd = J.data();
  Array H_out({n, n});
  Array f_out(n);
  double* H = H_out.mutable_data();
  double* f = f_out.mutable_data();
  // H = JᵀJ, f = -(Jᵀ v + μ q̇_prev).
  std::fill(H, H + n * n, 0.0);
  for (std::int64_t r = 0; r < m; ++r) {
    const double* row = Jd + n * r;
    for (std::int64_t i = 0; i < n; ++i) {
      const double ri = row[i];
      if (ri == 0.0) continue;
      double* Hi = H + n * i;
      for (std::int64_t j = i; j < n; ++j) Hi[j] += ri * row[j];
    }
  }
  for (std::int64_t i = 0; i < n; ++i) {
    for (std::int64_t j = 0; j < i; ++j) H[n * i + j] = H[n * j + i];
  }
  const double* vd = v.data();
  for (std::int64_t i = 0; i < n; ++i) {
    double s = 0.0;
    for (std::int64_t r = 0; r < m; ++r) s += Jd[n * r + i] * vd[r];
    f[i] = -s - smoothing * qdot_prev.data()[i];
  }
  bool ok = true;
  if (posture_weight > 0) {
    // N = ε (JᵀJ + ε I)^-1 (symmetric), N2 = β N N; f -= N2 k_p (q_nom - q); H += N2.
    const double eps = null_space_threshold;
    std::vector<double> S(H, H + n * n);
    for (std::int64_t i = 0; i < n; ++i) S[n * i + i] += eps;
    ok = cholesky(S, n);
    if (ok) {
      std::vector<double> N(n * n);  // column c of the inverse, solved L Lᵀ x = e_c
      std::vector<double> x(n);
      for (std::int64_t c = 0; c < n; ++c) {
        for (std::int64_t i = 0; i < n; ++i) {
          double t = (i == c) ? 1.0 : 0.0;
          for (std::int64_t l = 0; l < i; ++l) t -= S[n * i + l] * x[l];
          x[i] = t / S[n * i + i];
        }
        for (std::int64_t i = n - 1; i >= 0; --i) {
          double t = x[i];
          for (std::int64_t l = i + 1; l < n; ++l) t -= S[n * l + i] * x[l];
          x[i] = t / S[n * i + i];
        }
        for (std::int64_t i = 0; i < n; ++i) N[n * i + c] = eps * x[i];
      }
      std::vector<double> qp(n);
      for (std::int64_t i = 0; i < n; ++i) {
        qp[i] = posture_gain * (q_nominal.data()[i] - q.data()[i]);
      }
      for (std::int64_t i = 0; i < n; ++i) {
        for (std::int64_t j = 0; j < n; ++j) {
          double s = 0.0;
          for (std::int64_t l = 0; l < n; ++l) s += N[n * i + l] * N[n * l + j];
          s *= posture_weight;
          H[n * i + j] += s;
          f[i] -= s * qp[j];
        }
      }
    }
  }
  const double reg = damping * damping + smoothing;
  for (std::int64_t i = 0; i < n; ++i) H[n * i + i] += reg;
  const double cap = dt > 0 ? 1.0 / dt : std::numeric_limits<double>::infinity();
  const double rate_j = std::min(joint_limit_rate, cap);
  const double rate_c = std::min(collision_rate, cap);
  std::int64_t k = 0;
  for (std::int64_t p = 0; p < kp; ++p) k += pair_distance.data()[p] < influence_distance;
  Array A_out({k, n});
  Array lower_out(n + k), upper_out(n + k);
  double* A = A_out.mutable_data();
  double* lower = lower_out.mutable_data();
  double* upper = upper_out.mutable_data();
  // Joint-limit velocity damper ∩ speed limit (core/constrained_qp.py:joint_velocity_bounds).
  for (std::int64_t i = 0; i < n; ++i) {
    double lo = rate_j * (q_min.data()[i] - q.data()[i]);
    double hi = rate_j * (q_max.data()[i] - q.data()[i]);
    if (speed_limit) {
      lo = std::max(lo, -qdot_max.data()[i]);
      hi = std::min(hi, qdot_max.data()[i]);
    }
    lower[i] = lo;
    upper[i] = std::max(hi, lo);
  }
  const double* G = pair_gradient.data();
  std::int64_t row = 0;
  for (std::int64_t p = 0; p < kp; ++p) {
    const double d = pair_distance.data()[p];
    if (!(d < influence_distance)) continue;
    std::copy(G + n * p, G + n * (p + 1), A + n * row);
    const double gap = d - safety_distance;
    double bound = -rate_c * gap;
    if (gap > 0 && std::isfinite(collision_deceleration)) {
      bound = std::max(bound, -std::sqrt(2.0 * collision_deceleration * gap));
    }
    lower[n + row] = bound;
    upper[n + row] = std::numeric_limits<double>::infinity();
    ++row;
  }
  return py::make_tuple(ok, H_out, f_out, A_out, lower_out, upper_out);
}

}  // namespace

PYBIND11_MODULE(_kernels, module) {
  module.doc() = "Compiled per-step kernels of cclik_drake.core (see core/kernels.py).";
  module.def("world_kinematics", &world_kinematics);
  module.def("build_qp", &build_qp);
  module.def("body_poses", &body_poses);
}
