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
// - solve_qp: DAQP (third_party/daqp, the C library the `daqp` package wraps) on a
//   dense problem, as core/constrained_qp.py: solve_qp calls it.
// - PairResultReader: Drake's SignedDistancePair results read without a Python loop (the
//   distances of every checked pair and the close pairs' witness data).
// - PairQueries: Drake's query of the close pairs, asking Drake's narrow phase only for
//   the pairs whose bounding capsules come within the query distance; and every pair's
//   distance for the monitors, in closed form where the shapes allow (spheres, capsules,
//   a sphere or capsule clear of a box or an ellipsoid), by Drake's narrow phase for the
//   others.
// - TaskPositions: the descriptor positions at q (what the monitors record).
// - sosfilt: the second-order-sections filter of motion/filtering.py.
// - parse_number_rows: the frame rows of a BVH file (motion/bvh.py: _parse_frames).
// - QpControllerStep: one whole constrained_qp controller update after Drake's
//   signed-distance query (systems/constrained_clik.py: ConstrainedClik._update_qp, whose
//   numpy path it mirrors): forward kinematics, task error, Jacobians and gradients, the
//   QP, its solve (hard, then soft collision rows), the speed clip, the integration and
//   the joint-limit clamp, in one call.
// - PaperControllerStep: the same for the paper's methods hybrid, weighting,
//   virtual_surface and clik (ConstrainedClik._update): W of eqs 9-23 with the Δ rule's
//   history, eq 8's weighted damped solve, eq 24's virtual surface with its least-distance
//   programs, the joint-velocity limit, the integration and the clamp; rare branches it
//   does not have are deferred to the numpy update (see there).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <string>
#include <stdexcept>
#include <vector>

#include "api.h"  // DAQP (third_party/daqp/include)

namespace py = pybind11;

namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;
using Index = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;
using i64 = std::int64_t;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

void require(bool ok, const char* what) {
  if (!ok) throw std::invalid_argument(what);
}

// A deep copy of x, same shape (a py::array_t copy constructor would share the buffer).
template <typename T>
py::array_t<T, py::array::c_style | py::array::forcecast> copy_of(
    const py::array_t<T, py::array::c_style | py::array::forcecast>& x) {
  py::array_t<T, py::array::c_style | py::array::forcecast> out(
      std::vector<py::ssize_t>(x.shape(), x.shape() + x.ndim()));
  std::copy(x.data(), x.data() + x.size(), out.mutable_data());
  return out;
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

// ---- forward kinematics ------------------------------------------------------------------

// The joint tree of body_poses (see there), as flat row-major arrays.
struct JointTree {
  i64 nb = 0;
  const i64* order = nullptr;
  i64 num_order = 0;
  const i64* parent = nullptr;
  const double* X_PF = nullptr;
  const double* X_MC = nullptr;
  const i64* kind = nullptr;
  const i64* q_index = nullptr;
  const double* axis = nullptr;
};

// Checks every index of `tree` once (for num_q positions).
void check_tree(const JointTree& tree, i64 num_q) {
  for (i64 r = 0; r < tree.num_order; ++r) {
    const i64 b = tree.order[r];
    require(b >= 0 && b < tree.nb, "body_poses: body index out of range");
    const i64 p = tree.parent[b];
    require(p >= 0 && p < tree.nb, "body_poses: body index out of range");
    if (tree.kind[b] != 0) {
      require(tree.q_index[b] >= 0 && tree.q_index[b] < num_q,
              "body_poses: q_index out of range");
    }
  }
}

// X (16 nb) = the world pose of every body at q (indices checked by check_tree).
void forward_kinematics(const JointTree& tree, const double* qd, double* X) {
  std::fill(X, X + 16 * tree.nb, 0.0);
  for (i64 b = 0; b < tree.nb; ++b) {
    for (int i = 0; i < 4; ++i) X[16 * b + 5 * i] = 1.0;
  }
  for (i64 r = 0; r < tree.num_order; ++r) {
    const i64 b = tree.order[r];
    const i64 p = tree.parent[b];
    double M[16];  // X_FM X_MC
    const double* C = tree.X_MC + 16 * b;
    const i64 k = tree.kind[b];
    if (k == 0) {
      std::copy(C, C + 16, M);
    } else {
      const double qb = qd[tree.q_index[b]];
      const double* a = tree.axis + 3 * b;
      double F[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
      if (k == 1) {  // rotation by q about a (Rodrigues)
        const double c = std::cos(qb), s = std::sin(qb), t = 1.0 - c;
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
        F[3] = qb * a[0];
        F[7] = qb * a[1];
        F[11] = qb * a[2];
      }
      for (int i = 0; i < 4; ++i) {
        for (int j = 0; j < 4; ++j) {
          M[4 * i + j] = F[4 * i] * C[j] + F[4 * i + 1] * C[4 + j] + F[4 * i + 2] * C[8 + j] +
                         F[4 * i + 3] * C[12 + j];
        }
      }
    }
    const double* P = X + 16 * p;
    const double* PF = tree.X_PF + 16 * b;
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
}

JointTree tree_view(const Index& order, const Index& parent, const Array& X_PF,
                    const Array& X_MC, const Index& kind, const Index& q_index,
                    const Array& axis) {
  const i64 nb = parent.shape(0);
  require(X_PF.ndim() == 3 && X_PF.shape(0) == nb && X_MC.ndim() == 3 && X_MC.shape(0) == nb,
          "X_PF, X_MC: (nb, 4, 4)");
  require(kind.shape(0) == nb && q_index.shape(0) == nb && axis.ndim() == 2 &&
              axis.shape(0) == nb, "kind, q_index, axis: per body");
  return {nb, order.data(), order.shape(0), parent.data(), X_PF.data(), X_MC.data(),
          kind.data(), q_index.data(), axis.data()};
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
  const JointTree tree = tree_view(order, parent, X_PF, X_MC, kind, q_index, axis);
  check_tree(tree, q.shape(0));
  Array out({tree.nb, i64{4}, i64{4}});
  forward_kinematics(tree, q.data(), out.mutable_data());
  return out;
}

// ---- world kinematics --------------------------------------------------------------------

// The joint-axis tables of world_kinematics (see there).
struct AxisTables {
  i64 nb = 0, nv = 0, nt = 0, num_pairs = 0;
  const double* local = nullptr;
  const i64* local_body = nullptr;
  const i64* prismatic = nullptr;
  const double* support = nullptr;
  const i64* task_body = nullptr;
  const i64* side_body = nullptr;
  const double* side_X_BG = nullptr;
};

AxisTables axis_view(i64 nb, const Array& local, const Index& local_body,
                     const Index& prismatic, const Array& support, const Index& task_body,
                     const Index& side_body, const Array& side_X_BG) {
  AxisTables t;
  t.nb = nb;
  t.nv = prismatic.shape(0);
  t.nt = task_body.shape(0);
  const i64 num_sides = side_body.shape(0);
  t.num_pairs = num_sides / 2;
  const i64 nv = t.nv, nt = t.nt;
  require(local.ndim() == 2 && local.shape(0) == 2 * nv + nt && local.shape(1) == 4,
          "local: (2 nv + nt, 4)");
  require(local_body.shape(0) == 2 * nv + nt, "local_body: (2 nv + nt,)");
  require(support.ndim() == 2 && support.shape(0) == nb && support.shape(1) == nv,
          "support: (nb, nv)");
  require(side_X_BG.ndim() == 3 && side_X_BG.shape(0) == num_sides, "side_X_BG: (2 np, 4, 4)");
  for (i64 r = 0; r < 2 * nv + nt; ++r) {
    require(local_body.data()[r] >= 0 && local_body.data()[r] < nb,
            "local_body: body index out of range");
  }
  for (i64 i = 0; i < nt; ++i) {
    require(task_body.data()[i] >= 0 && task_body.data()[i] < nb, "task_body: out of range");
  }
  for (i64 s = 0; s < num_sides; ++s) {
    require(side_body.data()[s] >= 0 && side_body.data()[s] < nb, "side_body: out of range");
  }
  t.local = local.data();
  t.local_body = local_body.data();
  t.prismatic = prismatic.data();
  t.support = support.data();
  t.task_body = task_body.data();
  t.side_body = side_body.data();
  t.side_X_BG = side_X_BG.data();
  return t;
}

// Outputs of world_kinematics_into, sized by it.
struct WorldKinematics {
  std::vector<double> a, o;                  // (nv, 3) world joint axes and axis points
  std::vector<double> p_task, J_task;        // (nt, 3), (3 nt, nv)
  std::vector<double> p_WCa, p_WCb, n_BA;    // (k, 3) each
  std::vector<double> J_a, J_b, gradient;    // (k, 3, nv) twice, (k, nv)
};

// The arithmetic of world_kinematics (pair indices checked by the caller).
void world_kinematics_into(const AxisTables& T, const double* X, i64 k, const i64* active,
                           const i64* swapped, const double* p_ACa, const double* nhat,
                           const double* distance, WorldKinematics& out) {
  const i64 nv = T.nv, nt = T.nt, num_pairs = T.num_pairs;
  const double* L = T.local;
  const i64* lb = T.local_body;
  out.a.resize(3 * nv);
  out.o.resize(3 * nv);
  out.p_task.resize(3 * nt);
  out.J_task.resize(3 * nt * nv);
  for (i64 j = 0; j < nv; ++j) {
    transform(X + 16 * lb[j], L + 4 * j, L[4 * j + 3], &out.a[3 * j]);
    transform(X + 16 * lb[nv + j], L + 4 * (nv + j), L[4 * (nv + j) + 3], &out.o[3 * j]);
  }
  for (i64 t = 0; t < nt; ++t) {
    const i64 r = 2 * nv + t;
    transform(X + 16 * lb[r], L + 4 * r, L[4 * r + 3], &out.p_task[3 * t]);
  }
  const double* a = out.a.data();
  const double* o = out.o.data();
  for (i64 t = 0; t < nt; ++t) {
    point_jacobian(&out.p_task[3 * t], T.task_body[t], nv, a, o, T.prismatic, T.support,
                   &out.J_task[3 * nv * t]);
  }
  out.p_WCa.resize(3 * k);
  out.p_WCb.resize(3 * k);
  out.n_BA.resize(3 * k);
  out.J_a.resize(3 * nv * k);
  out.J_b.resize(3 * nv * k);
  out.gradient.resize(nv * k);
  double* pa = out.p_WCa.data();
  double* pb = out.p_WCb.data();
  double* nm = out.n_BA.data();
  double* g = out.gradient.data();
  const i64* sb = T.side_body;
  for (i64 i = 0; i < k; ++i) {
    const i64 pair = active[i];
    const bool swap = swapped[i] != 0;
    const i64 drake_a = pair + (swap ? num_pairs : 0);  // side row of Drake's A
    double p_B[3], p_drake_a[3], p_drake_b[3];
    transform(T.side_X_BG + 16 * drake_a, p_ACa + 3 * i, 1.0, p_B);
    transform(X + 16 * sb[drake_a], p_B, 1.0, p_drake_a);
    const double* n = nhat + 3 * i;
    const double d = distance[i];
    for (int c = 0; c < 3; ++c) p_drake_b[c] = p_drake_a[c] - d * n[c];
    const double sign = swap ? -1.0 : 1.0;
    for (int c = 0; c < 3; ++c) {
      pa[3 * i + c] = swap ? p_drake_b[c] : p_drake_a[c];
      pb[3 * i + c] = swap ? p_drake_a[c] : p_drake_b[c];
      nm[3 * i + c] = sign * n[c];
    }
    double* Jai = &out.J_a[3 * nv * i];
    double* Jbi = &out.J_b[3 * nv * i];
    point_jacobian(pa + 3 * i, sb[pair], nv, a, o, T.prismatic, T.support, Jai);
    point_jacobian(pb + 3 * i, sb[pair + num_pairs], nv, a, o, T.prismatic, T.support, Jbi);
    for (i64 j = 0; j < nv; ++j) {
      g[nv * i + j] = nm[3 * i] * (Jai[j] - Jbi[j]) +
                      nm[3 * i + 1] * (Jai[nv + j] - Jbi[nv + j]) +
                      nm[3 * i + 2] * (Jai[2 * nv + j] - Jbi[2 * nv + j]);
    }
  }
}

Array to_array(const std::vector<double>& x, std::vector<py::ssize_t> shape) {
  Array out(shape);
  std::copy(x.begin(), x.end(), out.mutable_data());
  return out;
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
  require(X_WB.ndim() == 3 && X_WB.shape(1) == 4 && X_WB.shape(2) == 4, "X_WB: (nb, 4, 4)");
  const AxisTables T = axis_view(X_WB.shape(0), local, local_body, prismatic, support,
                                 task_body, side_body, side_X_BG);
  const i64 k = active.shape(0);
  require(swapped.shape(0) == k && distance.shape(0) == k, "swapped, distance: (k,)");
  require(p_ACa.ndim() == 2 && p_ACa.shape(0) == k && p_ACa.shape(1) == 3, "p_ACa: (k, 3)");
  require(nhat.ndim() == 2 && nhat.shape(0) == k && nhat.shape(1) == 3, "nhat: (k, 3)");
  for (i64 i = 0; i < k; ++i) {
    require(active.data()[i] >= 0 && active.data()[i] < T.num_pairs, "active: out of range");
  }
  WorldKinematics out;
  world_kinematics_into(T, X_WB.data(), k, active.data(), swapped.data(), p_ACa.data(),
                        nhat.data(), distance.data(), out);
  const i64 nv = T.nv, nt = T.nt;
  return py::make_tuple(to_array(out.p_task, {nt, 3}), to_array(out.J_task, {3 * nt, nv}),
                        to_array(out.p_WCa, {k, 3}), to_array(out.p_WCb, {k, 3}),
                        to_array(out.n_BA, {k, 3}), to_array(out.J_a, {k, 3, nv}),
                        to_array(out.J_b, {k, 3, nv}), to_array(out.gradient, {k, nv}));
}

// ---- the constrained_qp problem -----------------------------------------------------------

struct QpParameters {
  double damping, smoothing, null_space_smoothing, posture_gain, posture_weight, null_space_threshold,
      joint_limit_rate, safety_distance, influence_distance, collision_rate,
      collision_deceleration, dt;
};

// The problem's matrices (H n x n, f n, A k x n, lower and upper n + k), sized by build.
struct QpMatrices {
  std::vector<double> H, f, A, lower, upper;
  i64 k = 0;
  // Work space of the null-space projector.
  std::vector<double> S, N, x, qp;
};

// The constrained_qp problem (core/constrained_qp.py: build_qp_reference); qdot_max null
// for no speed limit. False when JᵀJ + εI is not positive definite.
bool build_qp_into(i64 m, i64 n, const double* Jd, const double* vd, const double* q,
                   const double* q_min, const double* q_max, const double* q_nominal,
                   const double* qdot_prev, const double* qdot_max, i64 kp,
                   const double* pair_distance, const double* G, const QpParameters& c,
                   QpMatrices& out) {
  out.H.assign(n * n, 0.0);
  out.f.resize(n);
  double* H = out.H.data();
  double* f = out.f.data();
  // H = JᵀJ, f = -(Jᵀ v + μ q̇_prev).
  for (i64 r = 0; r < m; ++r) {
    const double* row = Jd + n * r;
    for (i64 i = 0; i < n; ++i) {
      const double ri = row[i];
      if (ri == 0.0) continue;
      double* Hi = H + n * i;
      for (i64 j = i; j < n; ++j) Hi[j] += ri * row[j];
    }
  }
  for (i64 i = 0; i < n; ++i) {
    for (i64 j = 0; j < i; ++j) H[n * i + j] = H[n * j + i];
  }
  for (i64 i = 0; i < n; ++i) {
    double s = 0.0;
    for (i64 r = 0; r < m; ++r) s += Jd[n * r + i] * vd[r];
    f[i] = -s - c.smoothing * qdot_prev[i];
  }
  bool ok = true;
  if (c.posture_weight > 0 || c.null_space_smoothing > 0) {
    // N = ε (JᵀJ + ε I)^-1 (symmetric), N2 = N N;
    // f -= N2 (β k_p (q_nom - q) + μ_N q̇_prev); H += (β + μ_N) N2.
    const double eps = c.null_space_threshold;
    out.S.assign(H, H + n * n);
    std::vector<double>& S = out.S;
    for (i64 i = 0; i < n; ++i) S[n * i + i] += eps;
    ok = cholesky(S, n);
    if (ok) {
      out.N.resize(n * n);  // column c of the inverse, solved L Lᵀ x = e_c
      out.x.resize(n);
      std::vector<double>& N = out.N;
      std::vector<double>& x = out.x;
      for (i64 col = 0; col < n; ++col) {
        for (i64 i = 0; i < n; ++i) {
          double t = (i == col) ? 1.0 : 0.0;
          for (i64 l = 0; l < i; ++l) t -= S[n * i + l] * x[l];
          x[i] = t / S[n * i + i];
        }
        for (i64 i = n - 1; i >= 0; --i) {
          double t = x[i];
          for (i64 l = i + 1; l < n; ++l) t -= S[n * l + i] * x[l];
          x[i] = t / S[n * i + i];
        }
        for (i64 i = 0; i < n; ++i) N[n * i + col] = eps * x[i];
      }
      out.qp.resize(n);
      for (i64 i = 0; i < n; ++i) {
        out.qp[i] = c.posture_weight * c.posture_gain * (q_nominal[i] - q[i]) +
                    c.null_space_smoothing * qdot_prev[i];
      }
      const double weight = c.posture_weight + c.null_space_smoothing;
      for (i64 i = 0; i < n; ++i) {
        for (i64 j = 0; j < n; ++j) {
          double s = 0.0;
          for (i64 l = 0; l < n; ++l) s += N[n * i + l] * N[n * l + j];
          H[n * i + j] += weight * s;
          f[i] -= s * out.qp[j];
        }
      }
    }
  }
  const double reg = c.damping * c.damping + c.smoothing;
  for (i64 i = 0; i < n; ++i) H[n * i + i] += reg;
  const double cap = c.dt > 0 ? 1.0 / c.dt : kInf;
  const double rate_j = std::min(c.joint_limit_rate, cap);
  const double rate_c = std::min(c.collision_rate, cap);
  i64 k = 0;
  for (i64 p = 0; p < kp; ++p) k += pair_distance[p] < c.influence_distance;
  out.k = k;
  out.A.resize(k * n);
  out.lower.resize(n + k);
  out.upper.resize(n + k);
  double* A = out.A.data();
  double* lower = out.lower.data();
  double* upper = out.upper.data();
  // Joint-limit velocity damper ∩ speed limit (core/constrained_qp.py:joint_velocity_bounds).
  for (i64 i = 0; i < n; ++i) {
    double lo = rate_j * (q_min[i] - q[i]);
    double hi = rate_j * (q_max[i] - q[i]);
    if (qdot_max != nullptr) {
      lo = std::max(lo, -qdot_max[i]);
      hi = std::min(hi, qdot_max[i]);
    }
    lower[i] = lo;
    upper[i] = std::max(hi, lo);
  }
  i64 row = 0;
  for (i64 p = 0; p < kp; ++p) {
    const double d = pair_distance[p];
    if (!(d < c.influence_distance)) continue;
    std::copy(G + n * p, G + n * (p + 1), A + n * row);
    const double gap = d - c.safety_distance;
    double bound = -rate_c * gap;
    if (gap > 0 && std::isfinite(c.collision_deceleration)) {
      bound = std::max(bound, -std::sqrt(2.0 * c.collision_deceleration * gap));
    }
    lower[n + row] = bound;
    upper[n + row] = kInf;
    ++row;
  }
  return ok;
}

// The constrained_qp problem; see core/constrained_qp.py:build_qp for the math and the
// argument meanings. qdot_max is empty for no speed limit. Returns
// (ok, H, f, A, lower, upper); ok is false when JᵀJ + εI is not positive definite.
py::tuple build_qp(const Array& J, const Array& v, const Array& q, const Array& q_min,
                   const Array& q_max, const Array& q_nominal, const Array& qdot_prev,
                   const Array& qdot_max, const Array& pair_distance,
                   const Array& pair_gradient, double damping, double smoothing,
                   double null_space_smoothing, double posture_gain, double posture_weight,
                   double null_space_threshold,
                   double joint_limit_rate, double safety_distance, double influence_distance,
                   double collision_rate, double collision_deceleration, double dt) {
  require(J.ndim() == 2, "J: (m, n)");
  const i64 m = J.shape(0);
  const i64 n = J.shape(1);
  require(v.shape(0) == m, "v: (m,)");
  for (const Array* x : {&q, &q_min, &q_max, &q_nominal, &qdot_prev}) {
    require(x->ndim() == 1 && x->shape(0) == n, "q, q_min, q_max, q_nominal, qdot_prev: (n,)");
  }
  const bool speed_limit = qdot_max.size() > 0;
  require(!speed_limit || qdot_max.shape(0) == n, "qdot_max: (n,) or empty");
  const i64 kp = pair_distance.shape(0);
  require(pair_gradient.size() == kp * n, "pair_gradient: (k, n)");
  const QpParameters c{damping, smoothing, null_space_smoothing, posture_gain, posture_weight,
                       null_space_threshold, joint_limit_rate, safety_distance,
                       influence_distance, collision_rate, collision_deceleration, dt};
  QpMatrices qp;
  const bool ok = build_qp_into(m, n, J.data(), v.data(), q.data(), q_min.data(),
                                q_max.data(), q_nominal.data(), qdot_prev.data(),
                                speed_limit ? qdot_max.data() : nullptr, kp,
                                pair_distance.data(), pair_gradient.data(), c, qp);
  const i64 k = qp.k;
  return py::make_tuple(ok, to_array(qp.H, {n, n}), to_array(qp.f, {n}),
                        to_array(qp.A, {k, n}), to_array(qp.lower, {n + k}),
                        to_array(qp.upper, {n + k}));
}

// ---- DAQP ---------------------------------------------------------------------------------

constexpr int kSoft = 8;  // DAQP's sense of a soft inequality (core/constrained_qp.py: _SOFT)

// min ½xᵀHx + fᵀx s.t. lower ≤ (x; A x) ≤ upper, with DAQP's default settings (as the
// `daqp` package's daqp.solve(H, f, A, upper, lower, sense) sets them); the first n
// bounds are simple bounds on x. soft_rows: the rows of A are soft. Returns the exit flag.
int daqp_dense(i64 n, i64 k, const double* H, const double* f, const double* A,
               const double* upper, const double* lower, bool soft_rows, double* x,
               std::vector<double>& lam, std::vector<int>& sense) {
  const i64 m = n + k;
  sense.assign(m, 0);
  if (soft_rows) std::fill(sense.begin() + n, sense.end(), kSoft);
  lam.resize(m);
  DAQPProblem problem{};
  problem.n = static_cast<int>(n);
  problem.m = static_cast<int>(m);
  problem.ms = static_cast<int>(n);
  problem.H = const_cast<double*>(H);
  problem.f = const_cast<double*>(f);
  problem.A = k ? const_cast<double*>(A) : nullptr;
  problem.bupper = const_cast<double*>(upper);
  problem.blower = const_cast<double*>(lower);
  problem.sense = sense.data();
  problem.break_points = nullptr;
  problem.nh = 0;
  problem.problem_type = 0;
  DAQPSettings settings;
  daqp_default_settings(&settings);
  DAQPResult result{};
  result.x = x;
  result.lam = lam.data();
  daqp_quadprog(&result, &problem, &settings);
  return result.exitflag;
}

// solve_qp(H, f, A, upper, lower, soft_rows) -> (x, exitflag): DAQP on a dense problem
// (the first n bounds are on x, the rest on the rows of A).
py::tuple solve_qp(const Array& H, const Array& f, const Array& A, const Array& upper,
                   const Array& lower, bool soft_rows) {
  const i64 n = f.shape(0);
  require(H.ndim() == 2 && H.shape(0) == n && H.shape(1) == n, "H: (n, n)");
  const i64 k = A.size() / std::max<i64>(n, 1);
  require(A.size() == k * n, "A: (k, n)");
  require(upper.shape(0) == n + k && lower.shape(0) == n + k, "upper, lower: (n + k,)");
  Array x(n);
  std::vector<double> lam;
  std::vector<int> sense;
  const int exitflag = daqp_dense(n, k, H.data(), f.data(), A.data(), upper.data(),
                                  lower.data(), soft_rows, x.mutable_data(), lam, sense);
  return py::make_tuple(x, exitflag);
}

// ---- lower bounds on pair distances ---------------------------------------------------------

// The distance between segments [p0, p1] and [q0, q1] (the clamped closest points of the
// two lines; a degenerate segment is a point), and where given the closest points'
// parameters: p0 + s (p1 - p0) and q0 + t (q1 - q0).
double segment_distance(const double* p0, const double* p1, const double* q0,
                        const double* q1, double* s_out = nullptr, double* t_out = nullptr) {
  constexpr double kTiny = 1e-18;
  double d1[3], d2[3], r[3];
  for (int i = 0; i < 3; ++i) {
    d1[i] = p1[i] - p0[i];
    d2[i] = q1[i] - q0[i];
    r[i] = p0[i] - q0[i];
  }
  const auto dot = [](const double* x, const double* y) {
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
  };
  const auto clamp01 = [](double x) { return std::min(std::max(x, 0.0), 1.0); };
  const double a = dot(d1, d1), e = dot(d2, d2), f = dot(d2, r);
  double s = 0.0, t = 0.0;
  if (a <= kTiny && e <= kTiny) {
    // two points
  } else if (a <= kTiny) {
    t = clamp01(f / e);
  } else {
    const double c = dot(d1, r);
    if (e <= kTiny) {
      s = clamp01(-c / a);
    } else {
      const double b = dot(d1, d2), denominator = a * e - b * b;
      s = denominator > 0.0 ? clamp01((b * f - c * e) / denominator) : 0.0;
      t = (b * s + f) / e;
      if (t < 0.0) {
        t = 0.0;
        s = clamp01(-c / a);
      } else if (t > 1.0) {
        t = 1.0;
        s = clamp01((b - c) / a);
      }
    }
  }
  double gap = 0.0;
  for (int i = 0; i < 3; ++i) {
    const double x = (p0[i] + s * d1[i]) - (q0[i] + t * d2[i]);
    gap += x * x;
  }
  if (s_out != nullptr) *s_out = s;
  if (t_out != nullptr) *t_out = t;
  return std::sqrt(gap);
}

// ---- reading Drake's signed-distance results -------------------------------------------

// The close pairs of one query: pair index, whether Drake's A is the model's B, Drake's
// witness point on its A (in that geometry's frame), the normal from B to A (world) and
// the distance -- what RobotKinematics.close_pairs reads in Python.
struct ClosePairs {
  std::vector<i64> active, swapped;
  std::vector<double> p_ACa, nhat, distance;
};

// The close pairs of a step in pair-index order (as RobotKinematics sorts them; the order
// of the collision rows decides DAQP's exact iterates and the sums' rounding): what
// world_kinematics_into and the steps read.
struct PackedPairs {
  std::vector<i64> order, active, swapped;
  std::vector<double> p_ACa, nhat, distance;

  // The k close pairs of any order into the arrays; pair indices must be in [0, np).
  void pack(i64 num_pairs, i64 k, const i64* act, const i64* swap, const double* p,
            const double* n, const double* d) {
    for (i64 i = 0; i < k; ++i) require(act[i] >= 0 && act[i] < num_pairs, "active: out of range");
    order.resize(k);
    std::iota(order.begin(), order.end(), i64{0});
    std::stable_sort(order.begin(), order.end(), [act](i64 x, i64 y) { return act[x] < act[y]; });
    active.resize(k);
    swapped.resize(k);
    p_ACa.resize(3 * k);
    nhat.resize(3 * k);
    distance.resize(k);
    for (i64 i = 0; i < k; ++i) {
      const i64 s = order[i];
      active[i] = act[s];
      swapped[i] = swap[s];
      distance[i] = d[s];
      for (int c = 0; c < 3; ++c) {
        p_ACa[3 * i + c] = p[3 * s + c];
        nhat[3 * i + c] = n[3 * s + c];
      }
    }
  }

  void pack(i64 num_pairs, const ClosePairs& close) {
    pack(num_pairs, close.active.size(), close.active.data(), close.swapped.data(),
         close.p_ACa.data(), close.nhat.data(), close.distance.data());
  }
};

// The data of a writable, C-contiguous float64 array of `size` entries (an output written
// in place, e.g. a view of a Drake state; never a silent copy).
double* writable(py::array& a, i64 size, const char* what) {
  require(a.dtype().is(py::dtype::of<double>()) && a.writeable() &&
              (a.flags() & py::array::c_style) && a.size() == size,
          what);
  return static_cast<double*>(a.mutable_data());
}

// Reads pydrake SignedDistancePair results (QueryObject.
// ComputeSignedDistancePairwiseClosestPoints) through their Python attributes, without a
// Python loop. Each result is matched to its checked pair by the GeometryId values of its
// (id_A, id_B), in either order (hash(GeometryId) is its value; the Python caller checks
// that before it uses the reader).
class PairResultReader {
 public:
  // id_a, id_b (np,): the GeometryId values of each checked pair's sides A and B.
  PairResultReader(const Index& id_a, const Index& id_b)
      : id_A_("id_A"), id_B_("id_B"), distance_("distance"), p_ACa_("p_ACa"),
        nhat_BA_W_("nhat_BA_W") {
    require(id_a.size() == id_b.size(), "id_a, id_b: (np,)");
    num_pairs_ = id_a.size();
    for (i64 j = 0; j < num_pairs_; ++j) {
      const i64 a = id_a.data()[j], b = id_b.data()[j];
      entries_.push_back({a, b, j, 0});
      entries_.push_back({b, a, j, 1});
    }
    std::sort(entries_.begin(), entries_.end());
  }

  i64 num_pairs() const { return num_pairs_; }

  // `distance` (np,) gets every pair's distance capped at `cap` (a pair missing from the
  // results, i.e. culled, reads as `cap`); `close` (if given) the pairs closer than
  // `jacobian_distance`, in result order. A result of an unchecked pair is skipped.
  void read(const py::list& results, double jacobian_distance, double cap, double* distance,
            ClosePairs* close) const {
    std::fill(distance, distance + num_pairs_, cap);
    if (close != nullptr) {
      close->active.clear();
      close->swapped.clear();
      close->p_ACa.clear();
      close->nhat.clear();
      close->distance.clear();
    }
    for (const py::handle result : results) {
      const i64 a = py::hash(result.attr(id_A_));
      const i64 b = py::hash(result.attr(id_B_));
      const auto found =
          std::lower_bound(entries_.begin(), entries_.end(), Entry{a, b, -1, 0});
      if (found == entries_.end() || found->a != a || found->b != b) continue;
      const double d = result.attr(distance_).cast<double>();
      distance[found->pair] = std::min(d, cap);
      if (close == nullptr || !(d < jacobian_distance)) continue;
      close->active.push_back(found->pair);
      close->swapped.push_back(found->swapped);
      close->distance.push_back(d);
      append3(result.attr(p_ACa_), &close->p_ACa);
      append3(result.attr(nhat_BA_W_), &close->nhat);
    }
  }

  // (distance, active, swapped, p_ACa (k, 3), nhat (k, 3), close distance (k,)).
  static py::tuple to_tuple(const Array& distance, const ClosePairs& close) {
    const py::ssize_t k = static_cast<py::ssize_t>(close.active.size());
    Index active(k), swapped(k);
    Array p_ACa(std::vector<py::ssize_t>{k, 3}), nhat(std::vector<py::ssize_t>{k, 3});
    Array close_distance(k);
    std::copy(close.active.begin(), close.active.end(), active.mutable_data());
    std::copy(close.swapped.begin(), close.swapped.end(), swapped.mutable_data());
    std::copy(close.p_ACa.begin(), close.p_ACa.end(), p_ACa.mutable_data());
    std::copy(close.nhat.begin(), close.nhat.end(), nhat.mutable_data());
    std::copy(close.distance.begin(), close.distance.end(), close_distance.mutable_data());
    return py::make_tuple(distance, active, swapped, p_ACa, nhat, close_distance);
  }

  // Every pair's distance written into `out` (np,), capped at `cap` (what the monitors
  // record), for results whose pairs are known: result i is of pair result_pair[i] (-1:
  // unchecked), e.g. an unculled query, which lists the same pairs in the same order at
  // every call (RobotKinematics._unculled_order); no GeometryId is read.
  void distances_by_order(const py::list& results, const Index& result_pair, double cap,
                          py::array out) const {
    double* distance = writable(out, num_pairs_, "out: writable float64 (np,)");
    require(result_pair.size() == static_cast<i64>(results.size()),
            "result_pair: one pair index per result");
    std::fill(distance, distance + num_pairs_, cap);
    const i64* pair = result_pair.data();
    i64 i = 0;
    for (const py::handle result : results) {
      const i64 j = pair[i++];
      if (j < 0) continue;
      require(j < num_pairs_, "result_pair: out of range");
      distance[j] = std::min(result.attr(distance_).cast<double>(), cap);
    }
  }

  // A SignedDistancePair 3-vector attribute appended to `out`.
  static void append3(const py::handle vector, std::vector<double>* out) {
    const Array v = py::cast<Array>(vector);
    require(v.size() == 3, "SignedDistancePair vector: 3 entries");
    out->insert(out->end(), v.data(), v.data() + 3);
  }

 private:
  struct Entry {
    i64 a, b, pair, swapped;
    bool operator<(const Entry& other) const {
      return a < other.a || (a == other.a && b < other.b);
    }
  };

  i64 num_pairs_ = 0;
  std::vector<Entry> entries_;
  py::str id_A_, id_B_, distance_, p_ACa_, nhat_BA_W_;
};

// The distance between segment [p0, p1] and the box |x_i| <= half_i, both in the box's
// frame (0 when they meet). The squared distance of the point at t, the sum over the axes
// where the point is outside of (|x_i(t)| - half_i)^2, is a quadratic in t between the t
// where a coordinate crosses a face's plane: minimised exactly on each such interval.
// Where given, t_out gets the closest point's parameter, p0 + t (p1 - p0) (the first
// minimiser found, in increasing t).
double segment_box_distance(const double* p0, const double* p1, const double* half,
                            double* t_out = nullptr) {
  double d[3], t[8];
  int n = 0;
  t[n++] = 0.0;
  t[n++] = 1.0;
  for (int i = 0; i < 3; ++i) {
    d[i] = p1[i] - p0[i];
    if (d[i] == 0.0) continue;
    for (const double face : {-half[i], half[i]}) {
      const double crossing = (face - p0[i]) / d[i];
      if (crossing > 0.0 && crossing < 1.0) t[n++] = crossing;
    }
  }
  std::sort(t, t + n);
  double best = kInf, best_t = 0.0;
  for (int k = 0; k + 1 < n; ++k) {
    const double a = t[k], b = t[k + 1], middle = 0.5 * (a + b);
    double offset[3] = {0.0, 0.0, 0.0}, slope[3] = {0.0, 0.0, 0.0};
    double c2 = 0.0, c1 = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double x = p0[i] + middle * d[i];
      if (x > half[i]) {
        offset[i] = p0[i] - half[i];
      } else if (x < -half[i]) {
        offset[i] = p0[i] + half[i];
      } else {
        continue;
      }
      slope[i] = d[i];
      c2 += d[i] * d[i];
      c1 += 2.0 * offset[i] * d[i];
    }
    const double s = c2 > 0.0 ? std::min(std::max(-c1 / (2.0 * c2), a), b) : a;
    double gap = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double x = offset[i] + s * slope[i];
      gap += x * x;
    }
    if (gap < best) {
      best = gap;
      best_t = s;
    }
  }
  if (t_out != nullptr) *t_out = best_t;
  return std::sqrt(best);
}

// The distance from point y to the ellipsoid sum (x_i / a_i)^2 <= 1, both in the
// ellipsoid's frame, and its closest point x; -1 when y is inside or on it. The closest
// point is x_i = a_i^2 y_i / (a_i^2 + t) where t > 0 solves
// F(t) = sum c_i / (a_i^2 + t)^2 = 1 with c_i = (a_i y_i)^2. F is convex and decreasing,
// so Newton's iterates from a t below the root rise monotonically to it (each tangent's
// zero stays below), to rounding; sqrt(sum c_i) - max a_i^2 is such a start.
double point_ellipsoid_distance(const double* y, const double* a, double* x) {
  double c[3], a2[3];
  double inside = 0.0, sum_c = 0.0, largest = 0.0;
  for (int i = 0; i < 3; ++i) {
    a2[i] = a[i] * a[i];
    c[i] = a2[i] * y[i] * y[i];
    inside += y[i] * y[i] / a2[i];
    sum_c += c[i];
    largest = std::max(largest, a2[i]);
  }
  if (!(inside > 1.0)) return -1.0;
  double t = std::max(0.0, std::sqrt(sum_c) - largest);
  for (int iteration = 0; iteration < 100; ++iteration) {
    double f = -1.0, slope = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double u = 1.0 / (a2[i] + t);
      f += c[i] * u * u;
      slope -= 2.0 * c[i] * u * u * u;
    }
    if (!(f > 0.0)) break;
    const double next = t - f / slope;
    if (!(next > t)) break;
    t = next;
  }
  double gap = 0.0;
  for (int i = 0; i < 3; ++i) {
    x[i] = a2[i] * y[i] / (a2[i] + t);
    gap += (y[i] - x[i]) * (y[i] - x[i]);
  }
  return std::sqrt(gap);
}

// The distance between segment [p0, p1] and the ellipsoid of semi-axes a, both in its
// frame, or -1 when they meet. Whether they meet is exact (the ellipsoid's quadratic form
// along the segment, minimised in closed form). The distance g(s) of the segment's point
// at s is convex with g'(s) = (y(s) - x(s)) . (p1 - p0) / g(s) (x the closest point), so
// its minimum is an end or the root of g', found by regula falsi (Illinois) safeguarded
// by bisection to 1e-14 of the segment. Where given, s_out gets the parameter of the
// closest point found, p0 + s (p1 - p0).
double segment_ellipsoid_distance(const double* p0, const double* p1, const double* a,
                                  double* s_out = nullptr) {
  double d[3];
  double c2 = 0.0, c1 = 0.0, c0 = -1.0;
  for (int i = 0; i < 3; ++i) {
    d[i] = p1[i] - p0[i];
    const double w = 1.0 / (a[i] * a[i]);
    c2 += w * d[i] * d[i];
    c1 += 2.0 * w * p0[i] * d[i];
    c0 += w * p0[i] * p0[i];
  }
  const double closest = c2 > 0.0 ? std::min(std::max(-c1 / (2.0 * c2), 0.0), 1.0) : 0.0;
  if (!(c2 * closest * closest + c1 * closest + c0 > 0.0)) return -1.0;
  double value = 0.0;
  const auto slope_at = [&](double s) {  // g'(s), with g(s) into value
    const double y[3] = {p0[0] + s * d[0], p0[1] + s * d[1], p0[2] + s * d[2]};
    double x[3];
    value = point_ellipsoid_distance(y, a, x);
    return ((y[0] - x[0]) * d[0] + (y[1] - x[1]) * d[1] + (y[2] - x[2]) * d[2]) / value;
  };
  if (s_out != nullptr) *s_out = 0.0;
  double lo = 0.0, f_lo = slope_at(0.0);
  const double g0 = value;
  if (c2 == 0.0 || f_lo >= 0.0) return g0;
  double hi = 1.0, f_hi = slope_at(1.0);
  if (s_out != nullptr) *s_out = 1.0;
  if (f_hi <= 0.0) return value;
  double best = std::min(g0, value);
  if (s_out != nullptr && g0 <= value) *s_out = 0.0;
  int side = 0;
  for (int iteration = 0; iteration < 200 && hi - lo > 1e-14; ++iteration) {
    double s = (lo * f_hi - hi * f_lo) / (f_hi - f_lo);
    if (!(s > lo && s < hi)) s = 0.5 * (lo + hi);
    const double f = slope_at(s);
    if (value < best && s_out != nullptr) *s_out = s;
    best = std::min(best, value);
    if (f == 0.0) break;
    if (f < 0.0) {
      lo = s;
      f_lo = f;
      if (side == -1) f_hi *= 0.5;
      side = -1;
    } else {
      hi = s;
      f_hi = f;
      if (side == 1) f_lo *= 0.5;
      side = 1;
    }
  }
  return best;
}

// ---- Drake's query of the close pairs ----------------------------------------------------

// Below this distance between two pair sides' cores [m] their normal is left to Drake.
constexpr double kCoreGap = 1e-9;

// A pair's witness data in closed form (PairQueries::closed_form): side A's nearest point
// and the unit normal from B to A, both in world.
struct Witness {
  double p_WA[3], n_BA[3];

  // From the cores' nearest points c_a, c_b (|c_a - c_b| = core > 0) and side A's radius.
  void set(const double* c_a, const double* c_b, double core, double radius_a) {
    for (int i = 0; i < 3; ++i) {
      n_BA[i] = (c_a[i] - c_b[i]) / core;
      p_WA[i] = c_a[i] - radius_a * n_BA[i];
    }
  }
};

// Finds the checked pairs closer than a query distance with Drake's narrow phase only
// where it is needed: each pair side has a capsule that contains its geometry (a segment
// between two points of the geometry's frame, swept by a sphere); a pair whose capsules
// are farther apart than the query distance is certainly beyond it and is not queried.
// The others are queried one by one (QueryObject.ComputeSignedDistancePairClosestPoints,
// the narrow phase of the broad-phase query, so the same numbers), or, when there are
// more than max_single_queries of them, all at once by Drake's broad phase
// (ComputeSignedDistancePairwiseClosestPoints(query distance)), whichever is faster.
class PairQueries {
 public:
  // id_a, id_b: each checked pair's pydrake GeometryIds (hash(GeometryId) is its value);
  // per pair side (np sides A, then np sides B): side_body (2 np,) the body of the
  // geometry (in body_poses' order), side_X_BG (2 np, 4, 4) its pose in that body, ends
  // (2 np, 2, 3) its capsule's segment in the geometry frame, radius (2 np,) (inf: no
  // bound, always queried).
  // The tables of body_poses come first (query_at's forward kinematics).
  PairQueries(const Index& order, const Index& parent, const Array& X_PF, const Array& X_MC,
              const Index& kind, const Index& q_index, const Array& axis,
              const py::list& id_a, const py::list& id_b, const Index& side_body,
              const Array& side_X_BG, const Array& ends, const Array& radius,
              i64 max_single_queries)
      : order_(copy_of(order)), parent_(copy_of(parent)), X_PF_(copy_of(X_PF)),
        X_MC_(copy_of(X_MC)), kind_(copy_of(kind)), q_index_(copy_of(q_index)),
        axis_(copy_of(axis)), side_body_(copy_of(side_body)), side_X_BG_(copy_of(side_X_BG)),
        ends_(copy_of(ends)), radius_(copy_of(radius)),
        max_single_queries_(max_single_queries), reader_(ids_of(id_a), ids_of(id_b)) {
    tree_ = tree_view(order_, parent_, X_PF_, X_MC_, kind_, q_index_, axis_);
    for (i64 b = 0; b < tree_.nb; ++b) {
      if (tree_.kind[b] != 0) num_q_ = std::max(num_q_, tree_.q_index[b] + 1);
    }
    check_tree(tree_, num_q_);
    X_.resize(16 * tree_.nb);
    num_pairs_ = static_cast<i64>(id_a.size());
    require(static_cast<i64>(id_b.size()) == num_pairs_, "id_a, id_b: one GeometryId per pair");
    require(side_body_.size() == 2 * num_pairs_ && side_X_BG_.size() == 32 * num_pairs_ &&
                ends_.size() == 12 * num_pairs_ && radius_.size() == 2 * num_pairs_,
            "side_body, radius (2 np,); side_X_BG (2 np, 4, 4); ends (2 np, 2, 3)");
    for (i64 j = 0; j < num_pairs_; ++j) {
      ids_a_.push_back(py::reinterpret_borrow<py::object>(id_a[j]));
      ids_b_.push_back(py::reinterpret_borrow<py::object>(id_b[j]));
      id_a_value_.push_back(py::hash(ids_a_.back()));
    }
    single_swapped_.assign(num_pairs_, -1);
  }

  i64 num_pairs() const { return num_pairs_; }

  // Marks the pair sides whose signed distance needs no Drake call (what exact() uses):
  // kind (2 np,) per side 0 (other shape), 1 (a sphere or capsule: its capsule is the
  // geometry itself), 2 (a box of half sizes half (2 np, 3), in the geometry frame) or 3
  // (an ellipsoid of semi-axes half).
  void set_exact_shapes(const Index& kind, const Array& half) {
    require(kind.size() == 2 * num_pairs_ && half.size() == 6 * num_pairs_,
            "kind (2 np,), half (2 np, 3)");
    shape_kind_.assign(kind.data(), kind.data() + kind.size());
    half_.assign(half.data(), half.data() + half.size());
  }

  // Pair j's signed distance at the body poses X (nb 4x4, row-major) when it needs no
  // Drake call, else NaN: two spheres or capsules (their segments' distance less both
  // radii, which holds in penetration too), or a sphere or capsule clear of a box or an
  // ellipsoid (its segment's distance from that shape less its radius). Drake's own
  // numbers for capsules and ellipsoids come from GJK, which can overstate a distance by
  // up to about 1 mm (tests/test_exact_distances.py), and from the same closed forms for
  // a sphere and a sphere or box.
  double exact(i64 j, const double* X, i64 nb) const { return closed_form(j, X, nb, nullptr); }

  // exact(), and where `witness` is given and the distance is not NaN, its witness data:
  // p_WA, the point of side A's geometry nearest to side B (world), and n_BA (world), the
  // unit normal from B to A, so that side B's point is p_WA - d n_BA. With c_A, c_B the
  // nearest points of the two cores (segments, or a box or ellipsoid itself),
  // n_BA = (c_A - c_B) / |c_A - c_B| and p_WA = c_A - r_A n_BA. NaN (Drake's narrow phase
  // decides) also where the cores meet or nearly meet (|c_A - c_B| <= 1e-9 m): the
  // normal is then undefined.
  double closed_form(i64 j, const double* X, i64 nb, Witness* witness) const {
    if (shape_kind_.empty()) return kNaN;
    const i64 sa = j, sb = num_pairs_ + j;
    const int ka = static_cast<int>(shape_kind_[sa]), kb = static_cast<int>(shape_kind_[sb]);
    const double ra = radius_.data()[sa], rb = radius_.data()[sb];
    if (ka == 1 && kb == 1) {
      double a[2][3], b[2][3], s = 0.0, t = 0.0;
      side_segment(sa, X, nb, a);
      side_segment(sb, X, nb, b);
      const double core = segment_distance(a[0], a[1], b[0], b[1], &s, &t);
      const double d = core - ra - rb;
      if (witness == nullptr) return d;
      if (!(core > kCoreGap)) return kNaN;
      double c_a[3], c_b[3];
      for (int i = 0; i < 3; ++i) {
        c_a[i] = a[0][i] + s * (a[1][i] - a[0][i]);
        c_b[i] = b[0][i] + t * (b[1][i] - b[0][i]);
      }
      witness->set(c_a, c_b, core, ra);
      return d;
    }
    if (std::min(ka, kb) != 1 || std::max(ka, kb) < 2) return kNaN;
    const bool a_swept = ka == 1;
    const i64 swept = a_swept ? sa : sb, other = a_swept ? sb : sa;
    double segment[2][3], X_WO[16], local[2][3];
    side_segment(swept, X, nb, segment);
    side_pose(other, X, nb, X_WO);
    for (int e = 0; e < 2; ++e) {
      for (int i = 0; i < 3; ++i) {  // R_WOᵀ (p_W - p_WO)
        double sum = 0.0;
        for (int r = 0; r < 3; ++r) sum += X_WO[4 * r + i] * (segment[e][r] - X_WO[4 * r + 3]);
        local[e][i] = sum;
      }
    }
    const double* half = half_.data() + 3 * other;
    const bool box = std::max(ka, kb) == 2;
    double at = 0.0;
    const double gap = box ? segment_box_distance(local[0], local[1], half, &at)
                           : segment_ellipsoid_distance(local[0], local[1], half, &at);
    const double r = radius_.data()[swept];
    const double d = gap - r;
    if (!(gap > 0.0 && d > 0.0)) return kNaN;  // penetration: Drake's depth
    if (witness == nullptr) return d;
    if (!(gap > kCoreGap)) return kNaN;
    double y[3], x[3];  // the segment's nearest point and the shape's, in the shape's frame
    for (int i = 0; i < 3; ++i) y[i] = local[0][i] + at * (local[1][i] - local[0][i]);
    if (box) {
      for (int i = 0; i < 3; ++i) x[i] = std::min(std::max(y[i], -half[i]), half[i]);
    } else if (point_ellipsoid_distance(y, half, x) < 0.0) {
      return kNaN;
    }
    double y_W[3], x_W[3];
    transform(X_WO, y, 1.0, y_W);
    transform(X_WO, x, 1.0, x_W);
    double core = 0.0;
    for (int i = 0; i < 3; ++i) core += (y_W[i] - x_W[i]) * (y_W[i] - x_W[i]);
    core = std::sqrt(core);
    if (!(core > kCoreGap)) return kNaN;
    if (a_swept) {
      witness->set(y_W, x_W, core, r);
    } else {
      witness->set(x_W, y_W, core, 0.0);
    }
    return d;
  }

  // A lower bound on pair j's signed distance at the body poses X: the distance of its
  // capsules' segments less their radii, less 1e-9 m for rounding; where that is below
  // `enough` and a side is a box or an ellipsoid, exact() less 1e-9 m if it applies
  // (tighter than that side's capsule, and costlier, so only computed when the capsules
  // do not settle the question; for spheres and capsules the two are the same).
  double bound(i64 j, const double* X, i64 nb, double enough) const {
    const double capsules = capsule_bound(j, X, nb);
    if (capsules >= enough || shape_kind_.empty() ||
        std::max(shape_kind_[j], shape_kind_[num_pairs_ + j]) < 2) {
      return capsules;
    }
    const double d = exact(j, X, nb);
    return std::isnan(d) ? capsules : std::max(capsules, d - 1e-9);
  }

  // bound()'s first part: the distance of pair j's capsules' segments less their radii
  // and 1e-9 m (-inf for a side without a bound).
  double capsule_bound(i64 j, const double* X, i64 nb) const {
    double ends[2][2][3];
    double radius = 0.0;
    for (int side = 0; side < 2; ++side) {
      const i64 s = side == 0 ? j : num_pairs_ + j;
      radius += radius_.data()[s];
      side_segment(s, X, nb, ends[side]);
    }
    if (!std::isfinite(radius)) return -kInf;
    return segment_distance(ends[0][0], ends[0][1], ends[1][0], ends[1][1]) - radius - 1e-9;
  }

  // bound() as tight as it gets.
  double tightest_bound(i64 j, const double* X, i64 nb) const { return bound(j, X, nb, kInf); }

  // Every pair's signed distance at q into out (np,): exact() where it applies, Drake's
  // narrow phase one pair at a time for the others, on the QueryObject at q that
  // query_at_q() returns (called only if a pair needs it). What the monitors record: no
  // cap, no culling. Returns how many pairs asked Drake.
  i64 distances_at(const Array& q, const py::object& query_at_q, py::array out) {
    require(q.size() >= num_q_, "q: the model's joint positions");
    double* distance = writable(out, num_pairs_, "out: writable float64 (np,)");
    forward_kinematics(tree_, q.data(), X_.data());
    i64 asked = 0;
    py::object single;
    for (i64 j = 0; j < num_pairs_; ++j) {
      distance[j] = exact(j, X_.data(), tree_.nb);
      if (!std::isnan(distance[j])) continue;
      if (!single) single = query_at_q().attr(single_);
      distance[j] = single(ids_a_[j], ids_b_[j]).attr(distance_).cast<double>();
      ++asked;
    }
    return asked;
  }

  // Every pair's bound (np,) at the body poses X_WB (nb, 4, 4) (for the tests).
  Array bounds(const Array& X_WB) const {
    return per_pair(X_WB, &PairQueries::tightest_bound);
  }

  // Every pair's exact() (np,) at the body poses X_WB (nb, 4, 4) (for the tests).
  Array exact_distances(const Array& X_WB) const {
    return per_pair(X_WB, &PairQueries::exact);
  }

  // The close pairs at the body poses X: `distance` (np,) gets every pair's distance
  // capped at query_distance (a pair beyond it reads as query_distance), `close` the pairs
  // closer than jacobian_distance (as PairResultReader::read gives them). A pair whose
  // bound proves it beyond query_distance is not computed. With closed_forms(), a pair
  // closed_form() covers is computed here (unswapped, its witness point in side A's
  // geometry frame); the others are asked of Drake on `source`: the QueryObject at X, or a
  // callable that returns it (called only when a pair needs Drake, e.g. to write q into
  // the scene graph's context first). Drake's pose update then runs once.
  void query(const double* X, i64 nb, const py::object& source, double jacobian_distance,
             double query_distance, double* distance, ClosePairs* close) {
    std::fill(distance, distance + num_pairs_, query_distance);
    close->active.clear();
    close->swapped.clear();
    close->p_ACa.clear();
    close->nhat.clear();
    close->distance.clear();
    candidates_.clear();
    for (i64 j = 0; j < num_pairs_; ++j) {
      // A pair is skipped only when a bound proves it is beyond (a NaN bound is not).
      if (!closed_forms_) {
        if (!(bound(j, X, nb, query_distance) >= query_distance)) candidates_.push_back(j);
        continue;
      }
      // The capsules first (cheap); then the closed form, computed once, both decides
      // and gives the witness data (it is the tighter bound of bound() where it applies).
      if (capsule_bound(j, X, nb) >= query_distance) continue;
      Witness w;
      const double d = closed_form(j, X, nb, &w);
      if (std::isnan(d)) {
        candidates_.push_back(j);
        continue;
      }
      if (!(d < query_distance)) continue;  // beyond: it reads as query_distance
      distance[j] = d;
      if (!(d < jacobian_distance)) continue;
      double X_WA[16], p_A[3];
      side_pose(j, X, nb, X_WA);
      for (int i = 0; i < 3; ++i) {  // R_WAᵀ (p_WA - p_WoA)
        double sum = 0.0;
        for (int r = 0; r < 3; ++r) sum += X_WA[4 * r + i] * (w.p_WA[r] - X_WA[4 * r + 3]);
        p_A[i] = sum;
      }
      close->active.push_back(j);
      close->swapped.push_back(0);
      close->distance.push_back(d);
      close->p_ACa.insert(close->p_ACa.end(), p_A, p_A + 3);
      close->nhat.insert(close->nhat.end(), w.n_BA, w.n_BA + 3);
    }
    if (candidates_.empty()) return;
    const py::object query = PyCallable_Check(source.ptr()) ? source() : source;
    if (static_cast<i64>(candidates_.size()) > max_single_queries_) {
      const py::list results = query.attr(pairwise_)(query_distance);
      broad_distance_.resize(num_pairs_);
      reader_.read(results, jacobian_distance, query_distance, broad_distance_.data(),
                   &broad_);
      asked_.assign(num_pairs_, 0);
      for (const i64 j : candidates_) {
        asked_[j] = 1;
        distance[j] = broad_distance_[j];
      }
      for (size_t i = 0; i < broad_.active.size(); ++i) {
        if (!asked_[broad_.active[i]]) continue;
        close->active.push_back(broad_.active[i]);
        close->swapped.push_back(broad_.swapped[i]);
        close->distance.push_back(broad_.distance[i]);
        close->p_ACa.insert(close->p_ACa.end(), &broad_.p_ACa[3 * i], &broad_.p_ACa[3 * i] + 3);
        close->nhat.insert(close->nhat.end(), &broad_.nhat[3 * i], &broad_.nhat[3 * i] + 3);
      }
      return;
    }
    const py::object single = query.attr(single_);
    for (const i64 j : candidates_) {
      const py::object result = single(ids_a_[j], ids_b_[j]);
      // Drake orders a result's two geometries by id, the same way at every call:
      // whether its A is the pair's B is read once per pair.
      if (single_swapped_[j] < 0) {
        single_swapped_[j] = py::hash(result.attr(id_A_)) != id_a_value_[j];
      }
      const double d = result.attr(distance_).cast<double>();
      distance[j] = std::min(d, query_distance);
      if (!(d < jacobian_distance)) continue;
      close->active.push_back(j);
      close->swapped.push_back(single_swapped_[j]);
      close->distance.push_back(d);
      PairResultReader::append3(result.attr(p_ACa_), &close->p_ACa);
      PairResultReader::append3(result.attr(nhat_BA_W_), &close->nhat);
    }
  }

  // Whether query() computes the pairs closed_form() covers itself (true, the default) or
  // asks Drake for every pair (its GJK numbers; the tests' reference).
  bool closed_forms() const { return closed_forms_; }
  void set_closed_forms(bool on) { closed_forms_ = on; }

  // query() at the joint positions q (the body poses by body_poses' forward kinematics;
  // `query` must be the QueryObject at q): (distance (np,), active, swapped, p_ACa (k, 3),
  // nhat (k, 3), close distance (k,)), the arrays RobotKinematics.close_pairs gives.
  py::tuple query_at(const Array& q, const py::object& query, double jacobian_distance,
                     double query_distance) {
    require(q.size() >= num_q_, "q: the model's joint positions");
    forward_kinematics(tree_, q.data(), X_.data());
    Array distance(num_pairs_);
    this->query(X_.data(), tree_.nb, query, jacobian_distance, query_distance,
                distance.mutable_data(), &close_);
    return PairResultReader::to_tuple(distance, close_);
  }

 private:
  // (np,) of `of`(j, X_WB) for every pair j.
  Array per_pair(const Array& X_WB, double (PairQueries::*of)(i64, const double*, i64) const)
      const {
    require(X_WB.ndim() == 3 && X_WB.shape(1) == 4 && X_WB.shape(2) == 4,
            "X_WB: (nb, 4, 4)");
    Array out(num_pairs_);
    for (i64 j = 0; j < num_pairs_; ++j) {
      out.mutable_data()[j] = (this->*of)(j, X_WB.data(), X_WB.shape(0));
    }
    return out;
  }

  // Side s's geometry pose X_WG (4x4, row-major) at the body poses X.
  void side_pose(i64 s, const double* X, i64 nb, double* X_WG) const {
    const i64 body = side_body_.data()[s];
    require(body >= 0 && body < nb, "side_body: body index out of range");
    const double* X_WB = X + 16 * body;
    const double* X_BG = side_X_BG_.data() + 16 * s;
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) {
        double sum = 0.0;
        for (int l = 0; l < 4; ++l) sum += X_WB[4 * r + l] * X_BG[4 * l + c];
        X_WG[4 * r + c] = sum;
      }
    }
  }

  // Side s's capsule segment in world at the body poses X.
  void side_segment(i64 s, const double* X, i64 nb, double ends[2][3]) const {
    double X_WG[16];
    side_pose(s, X, nb, X_WG);
    for (int e = 0; e < 2; ++e) transform(X_WG, ends_.data() + 6 * s + 3 * e, 1.0, ends[e]);
  }

  static Index ids_of(const py::list& ids) {
    Index out(static_cast<py::ssize_t>(ids.size()));
    for (size_t j = 0; j < ids.size(); ++j) out.mutable_data()[j] = py::hash(ids[j]);
    return out;
  }

  Index order_, parent_;
  Array X_PF_, X_MC_;
  Index kind_, q_index_;
  Array axis_;
  Index side_body_;
  Array side_X_BG_, ends_, radius_;
  i64 max_single_queries_ = 0, num_pairs_ = 0, num_q_ = 0;
  JointTree tree_;
  std::vector<double> X_;
  ClosePairs close_, broad_;
  std::vector<double> broad_distance_;
  std::vector<char> asked_;
  bool closed_forms_ = true;
  PairResultReader reader_;
  std::vector<py::object> ids_a_, ids_b_;
  std::vector<i64> id_a_value_, single_swapped_, candidates_, shape_kind_;
  std::vector<double> half_;
  py::str pairwise_{"ComputeSignedDistancePairwiseClosestPoints"},
      single_{"ComputeSignedDistancePairClosestPoints"}, id_A_{"id_A"},
      distance_{"distance"}, p_ACa_{"p_ACa"}, nhat_BA_W_{"nhat_BA_W"};
};

// ---- the MOTION rows of a BVH file ----------------------------------------------------------

// The whitespace-separated numbers of `rows` lines of text, `columns` on each (the frame
// rows of motion/bvh.py: _parse_frames, which it speeds up), as a (rows, columns) array;
// None when the text has another number of lines, a line another number of words, or a
// word that std::from_chars does not read whole as a number (the Python parser then reads
// the rows again and names the fault). from_chars rounds correctly, as Python's float
// does, so the numbers it reads are the same; it takes no leading '+' or '_' separators,
// which the Python parser then reads.
py::object parse_number_rows(const std::string& text, i64 rows, i64 columns) {
  require(rows >= 0 && columns >= 0, "rows, columns: >= 0");
  Array out(std::vector<py::ssize_t>{rows, columns});
  double* value = out.mutable_data();
  const char* c = text.data();
  const char* const end = c + text.size();
  const auto blank = [](char ch) { return ch == ' ' || ch == '\t' || ch == '\r' || ch == '\f' ||
                                           ch == '\v'; };
  for (i64 row = 0; row < rows; ++row) {
    i64 column = 0;
    while (true) {
      while (c < end && blank(*c)) ++c;
      if (c == end || *c == '\n') break;
      if (column == columns) return py::none();
      const auto [next, error] = std::from_chars(c, end, value[row * columns + column]);
      if (error != std::errc() || (next < end && !blank(*next) && *next != '\n')) {
        return py::none();
      }
      c = next;
      ++column;
    }
    if (column != columns) return py::none();
    if (row + 1 < rows) {
      if (c == end) return py::none();
      ++c;  // the newline
    }
  }
  while (c < end && (blank(*c) || *c == '\n')) ++c;
  if (c != end) return py::none();
  return out;
}

// ---- the low-pass filter of the motion samples ---------------------------------------------

// The cascade of second-order sections sos (S, 6) along axis 0 of x (N, C) from the
// states zi (S, 2, C), in direct form II transposed (motion/filtering.py: _sosfilt, whose
// numpy loop it replaces; the same operations in the same order).
Array sosfilt(const Array& sos, const Array& x, const Array& zi) {
  require(sos.ndim() == 2 && sos.shape(1) == 6, "sos: (S, 6)");
  require(x.ndim() == 2, "x: (N, C)");
  const i64 S = sos.shape(0), N = x.shape(0), C = x.shape(1);
  require(zi.ndim() == 3 && zi.shape(0) == S && zi.shape(1) == 2 && zi.shape(2) == C,
          "zi: (S, 2, C)");
  Array out({N, C});
  double* y = out.mutable_data();
  std::copy(x.data(), x.data() + N * C, y);
  for (i64 s = 0; s < S; ++s) {
    const double* c = sos.data() + 6 * s;
    const double b0 = c[0], b1 = c[1], b2 = c[2], a1 = c[4], a2 = c[5];
    for (i64 ch = 0; ch < C; ++ch) {
      double z0 = zi.data()[(2 * s) * C + ch], z1 = zi.data()[(2 * s + 1) * C + ch];
      for (i64 n = 0; n < N; ++n) {
        const double xn = y[n * C + ch];
        const double yn = b0 * xn + z0;
        z0 = b1 * xn - a1 * yn + z1;
        z1 = b2 * xn - a2 * yn;
        y[n * C + ch] = yn;
      }
    }
  }
  return out;
}

// ---- descriptor positions of a joint configuration ---------------------------------------

// The world positions of the task descriptors (RobotKinematics.task_positions) by the
// forward kinematics of body_poses, for the monitors that record them at every step.
class TaskPositions {
 public:
  // The tables of body_poses; task_body (nt,) and task_p_BF (nt, 3): each descriptor's
  // body and its position in that body's frame.
  TaskPositions(const Index& order, const Index& parent, const Array& X_PF, const Array& X_MC,
                const Index& kind, const Index& q_index, const Array& axis,
                const Index& task_body, const Array& task_p_BF)
      : order_(copy_of(order)), parent_(copy_of(parent)), X_PF_(copy_of(X_PF)),
        X_MC_(copy_of(X_MC)), kind_(copy_of(kind)), q_index_(copy_of(q_index)),
        axis_(copy_of(axis)), task_body_(copy_of(task_body)), task_p_BF_(copy_of(task_p_BF)) {
    tree_ = tree_view(order_, parent_, X_PF_, X_MC_, kind_, q_index_, axis_);
    nt_ = task_body_.size();
    require(task_p_BF_.size() == 3 * nt_, "task_p_BF: (nt, 3)");
    for (i64 t = 0; t < nt_; ++t) {
      require(task_body_.data()[t] >= 0 && task_body_.data()[t] < tree_.nb,
              "task_body: body index out of range");
    }
    num_q_ = 0;
    for (i64 b = 0; b < tree_.nb; ++b) {
      if (tree_.kind[b] != 0) num_q_ = std::max(num_q_, tree_.q_index[b] + 1);
    }
    check_tree(tree_, num_q_);
    X_.resize(16 * tree_.nb);
  }

  // The descriptor positions (3 nt,) at q (at least the tree's positions) into `out`.
  void positions_into(const Array& q, py::array out) {
    require(q.size() >= num_q_, "q: the model's joint positions");
    double* p = writable(out, 3 * nt_, "out: writable float64 (3 nt,)");
    forward_kinematics(tree_, q.data(), X_.data());
    for (i64 t = 0; t < nt_; ++t) {
      transform(X_.data() + 16 * task_body_.data()[t], task_p_BF_.data() + 3 * t, 1.0,
                p + 3 * t);
    }
  }

 private:
  Index order_, parent_;
  Array X_PF_, X_MC_;
  Index kind_, q_index_;
  Array axis_;
  Index task_body_;
  Array task_p_BF_;
  JointTree tree_;
  i64 nt_ = 0, num_q_ = 0;
  std::vector<double> X_;
};

// ---- the whole constrained_qp update --------------------------------------------------------

// Flags of QpControllerStep::step.
constexpr int kClamped = 1;             // q was clamped to a joint limit (beyond tolerance)
constexpr int kFailed = 2;              // the solver failed (zero velocity commanded)
constexpr int kNonFiniteStep = 4;       // the step was not finite (zero velocity commanded)
constexpr int kNonFiniteReference = 8;  // some reference was not finite (held, see step)

class QpControllerStep {
 public:
  // Tables: those of body_poses and world_kinematics; q_min, q_max, q_nominal (n,);
  // qdot_max (n,) or empty; gains (3 nt,) per task row; the QP's parameters; the
  // tolerance beyond which a clamp counts.
  QpControllerStep(const Index& order, const Index& parent, const Array& X_PF,
                   const Array& X_MC, const Index& kind, const Index& q_index,
                   const Array& axis, const Array& local, const Index& local_body,
                   const Index& prismatic, const Array& support, const Index& task_body,
                   const Index& side_body, const Array& side_X_BG, const Array& q_min,
                   const Array& q_max, const Array& q_nominal, const Array& qdot_max,
                   const Array& gains, double damping, double smoothing,
                   double null_space_smoothing, double posture_gain, double posture_weight,
                   double null_space_threshold,
                   double joint_limit_rate, double safety_distance,
                   double influence_distance, double collision_rate,
                   double collision_deceleration, double dt, double clamp_tolerance)
      : order_(copy_of(order)), parent_(copy_of(parent)), X_PF_(copy_of(X_PF)),
        X_MC_(copy_of(X_MC)), kind_(copy_of(kind)), q_index_(copy_of(q_index)),
        axis_(copy_of(axis)), local_(copy_of(local)), local_body_(copy_of(local_body)),
        prismatic_(copy_of(prismatic)), support_(copy_of(support)),
        task_body_(copy_of(task_body)), side_body_(copy_of(side_body)),
        side_X_BG_(copy_of(side_X_BG)), q_min_(copy_of(q_min)), q_max_(copy_of(q_max)),
        q_nominal_(copy_of(q_nominal)), qdot_max_(copy_of(qdot_max)), gains_(copy_of(gains)),
        params_{damping, smoothing, null_space_smoothing, posture_gain, posture_weight,
                null_space_threshold, joint_limit_rate, safety_distance, influence_distance,
                collision_rate, collision_deceleration, dt},
        clamp_tolerance_(clamp_tolerance) {
    // The views point into the owned copies (the caller's arrays may change later).
    tree_ = tree_view(order_, parent_, X_PF_, X_MC_, kind_, q_index_, axis_);
    axes_ = axis_view(tree_.nb, local_, local_body_, prismatic_, support_, task_body_,
                      side_body_, side_X_BG_);
    n_ = axes_.nv;
    check_tree(tree_, n_);
    require(q_min_.size() == n_ && q_max_.size() == n_ && q_nominal_.size() == n_,
            "q_min, q_max, q_nominal: (n,)");
    require(qdot_max_.size() == 0 || qdot_max_.size() == n_, "qdot_max: (n,) or empty");
    require(gains_.size() == 3 * axes_.nt, "gains: (3 nt,)");
    require(dt > 0, "dt > 0");
    X_.resize(16 * tree_.nb);
  }

  // One update: q, qdot_prev (n,); x_ref, x_dot_ref (3 nt,); the close pairs of Drake's
  // query in any order: active (pair index), swapped, p_ACa (k, 3), nhat (k, 3), distance
  // (k,) as RobotKinematics.evaluate reads them. Returns (q_next, qdot, error, flags):
  // q_next = clamp(q + dt clip(q̇*)), qdot = (q_next - q) / dt, error (3 nt,) the task
  // error (0 for a descriptor held for a non-finite reference position), flags the OR of
  // kClamped, kFailed, kNonFiniteStep, kNonFiniteReference.
  py::tuple step(const Array& q, const Array& qdot_prev, const Array& x_ref,
                 const Array& x_dot_ref, const Index& active, const Index& swapped,
                 const Array& p_ACa, const Array& nhat, const Array& distance) {
    check_inputs(q, qdot_prev, x_ref, x_dot_ref);
    const i64 k = active.size();
    require(swapped.size() == k && distance.size() == k && p_ACa.size() == 3 * k &&
                nhat.size() == 3 * k, "pairs: active, swapped, distance (k,); p_ACa, nhat (k, 3)");
    packed_.pack(axes_.num_pairs, k, active.data(), swapped.data(), p_ACa.data(), nhat.data(),
                 distance.data());
    Array q_next(n_), qdot(n_), error(3 * axes_.nt);
    forward_kinematics(tree_, q.data(), X_.data());
    const int flags = update(q.data(), qdot_prev.data(), x_ref.data(), x_dot_ref.data(), k,
                             q_next.mutable_data(), qdot.mutable_data(), error.mutable_data());
    return py::make_tuple(q_next, qdot, error, flags);
  }

  // The same update with the close pairs' query made here by `pairs` (PairQueries::query;
  // `query` the scene graph's QueryObject at q, or a callable that returns it), written
  // in place into q_next, qdot (n,), error (3 nt,) and distance (np,: every pair's
  // distance, a pair beyond query_distance reading as query_distance), e.g. views of the
  // controller's next state. Returns the flags.
  int step_query(const Array& q, const Array& qdot_prev, const Array& x_ref,
                 const Array& x_dot_ref, const py::object& query, PairQueries& pairs,
                 double jacobian_distance, double query_distance, py::array q_next,
                 py::array qdot, py::array error, py::array distance) {
    check_inputs(q, qdot_prev, x_ref, x_dot_ref);
    require(pairs.num_pairs() == axes_.num_pairs, "pairs: the model's checked pairs");
    double* q_next_out = writable(q_next, n_, "q_next: writable float64 (n,)");
    double* qdot_out = writable(qdot, n_, "qdot: writable float64 (n,)");
    double* error_out = writable(error, 3 * axes_.nt, "error: writable float64 (3 nt,)");
    double* distance_out = writable(distance, axes_.num_pairs,
                                    "distance: writable float64 (np,)");
    forward_kinematics(tree_, q.data(), X_.data());
    pairs.query(X_.data(), tree_.nb, query, jacobian_distance, query_distance, distance_out,
                &close_);
    const i64 k = close_.active.size();
    packed_.pack(axes_.num_pairs, close_);
    return update(q.data(), qdot_prev.data(), x_ref.data(), x_dot_ref.data(), k, q_next_out,
                  qdot_out, error_out);
  }

 private:
  void check_inputs(const Array& q, const Array& qdot_prev, const Array& x_ref,
                    const Array& x_dot_ref) const {
    require(q.size() == n_ && qdot_prev.size() == n_, "q, qdot_prev: (n,)");
    require(x_ref.size() == 3 * axes_.nt && x_dot_ref.size() == 3 * axes_.nt,
            "x_ref, x_dot_ref: (3 nt,)");
  }

  // The update of the k packed close pairs, into q_next, qdot (n,) and error (3 nt,)
  // (the body poses X_ of q are computed).
  int update(const double* qd, const double* qdot_prev, const double* xr, const double* xv,
             i64 k, double* q_next, double* qdot, double* error) {
    const i64 n = n_, nt = axes_.nt, m = 3 * nt;
    world_kinematics_into(axes_, X_.data(), k, packed_.active.data(), packed_.swapped.data(),
                          packed_.p_ACa.data(), packed_.nhat.data(), packed_.distance.data(), kin_);
    // Task error and command v = ẋ_r + K e; a descriptor with a non-finite reference
    // position is held (no error, no feed-forward), one with a non-finite velocity alone
    // loses its feed-forward.
    int flags = 0;
    v_.resize(m);
    for (i64 t = 0; t < nt; ++t) {
      bool position_ok = true, velocity_ok = true;
      for (int c = 0; c < 3; ++c) {
        position_ok = position_ok && std::isfinite(xr[3 * t + c]);
        velocity_ok = velocity_ok && std::isfinite(xv[3 * t + c]);
      }
      if (!(position_ok && velocity_ok)) flags |= kNonFiniteReference;
      for (int c = 0; c < 3; ++c) {
        const i64 r = 3 * t + c;
        error[r] = position_ok ? xr[r] - kin_.p_task[r] : 0.0;
        const double feed_forward = (position_ok && velocity_ok) ? xv[r] : 0.0;
        v_[r] = feed_forward + gains_.data()[r] * error[r];
      }
    }
    const double* qdot_max = qdot_max_.size() == 0 ? nullptr : qdot_max_.data();
    const bool ok = build_qp_into(m, n, kin_.J_task.data(), v_.data(), qd, q_min_.data(),
                                  q_max_.data(), q_nominal_.data(), qdot_prev,
                                  qdot_max, k, packed_.distance.data(), kin_.gradient.data(),
                                  params_, qp_);
    qdot_.assign(n, 0.0);
    if (!ok) {  // only from non-finite kinematics (JᵀJ + ε I is positive definite)
      flags |= kFailed | kNonFiniteStep;
    } else {
      const i64 rows = qp_.k;
      int exitflag = daqp_dense(n, rows, qp_.H.data(), qp_.f.data(), qp_.A.data(),
                                qp_.upper.data(), qp_.lower.data(), false, qdot_.data(),
                                lam_, sense_);
      if (exitflag < 1 && rows > 0) {
        exitflag = daqp_dense(n, rows, qp_.H.data(), qp_.f.data(), qp_.A.data(),
                              qp_.upper.data(), qp_.lower.data(), true, qdot_.data(), lam_,
                              sense_);
      }
      if (exitflag < 1) {
        flags |= kFailed;
        std::fill(qdot_.begin(), qdot_.end(), 0.0);
      }
      for (i64 i = 0; i < n; ++i) {
        if (!std::isfinite(qdot_[i])) {
          flags |= kNonFiniteStep;
          std::fill(qdot_.begin(), qdot_.end(), 0.0);
          break;
        }
      }
    }
    // Speed clip, q ← q + Δt q̇, clamp to the limits (controller_base._finish_bounded_step).
    const double dt = params_.dt;
    bool clamped = false;
    for (i64 i = 0; i < n; ++i) {
      double v = qdot_[i];
      if (qdot_max != nullptr) v = std::min(std::max(v, -qdot_max[i]), qdot_max[i]);
      const double free = qd[i] + dt * v;
      const double held = std::min(std::max(free, q_min_.data()[i]), q_max_.data()[i]);
      const double moved = held - free;
      clamped = clamped || moved > clamp_tolerance_ || moved < -clamp_tolerance_;
      q_next[i] = held;
      qdot[i] = (held - qd[i]) / dt;
    }
    if (clamped) flags |= kClamped;
    return flags;
  }

  Index order_, parent_;
  Array X_PF_, X_MC_;
  Index kind_, q_index_;
  Array axis_, local_;
  Index local_body_, prismatic_;
  Array support_;
  Index task_body_, side_body_;
  Array side_X_BG_, q_min_, q_max_, q_nominal_, qdot_max_, gains_;
  QpParameters params_;
  double clamp_tolerance_;
  JointTree tree_;
  AxisTables axes_;
  i64 n_ = 0;
  // Per-step work space (reused).
  std::vector<double> X_, v_, qdot_, lam_;
  PackedPairs packed_;
  std::vector<int> sense_;
  ClosePairs close_;
  WorldKinematics kin_;
  QpMatrices qp_;
};


// ---- the paper's methods: weighting (eqs 9-23), virtual surface (eq 24), hybrid -----------
//
// PaperControllerStep below runs ConstrainedClik._update for the methods hybrid, weighting,
// virtual_surface and clik at the configs ConstrainedClik accepts for it (see there). The
// helpers mirror core/joint_limit_weighting.py, core/collision_weighting.py,
// core/pseudo_inverse.py, core/virtual_surface.py and core/clik.py. Where the numpy code
// takes a rare branch this code does not have (an SVD for a negligible damping, the
// least-squares fallbacks of an infeasible least-distance program, a zero distance
// gradient, non-finite values), the step reports kDefer and the caller runs the numpy
// update instead, so the results are always the reference's.

// A dense row-major matrix (small: at most a few dozen rows and columns).
struct Mat {
  i64 rows = 0, cols = 0;
  std::vector<double> a;
  void resize(i64 r, i64 c) {
    rows = r;
    cols = c;
    a.assign(r * c, 0.0);
  }
  double& operator()(i64 i, i64 j) { return a[cols * i + j]; }
  double operator()(i64 i, i64 j) const { return a[cols * i + j]; }
};

// Solves L Lᵀ x = b in place (L from cholesky, lower, row-major n x n).
void cholesky_solve(const std::vector<double>& L, i64 n, double* b) {
  for (i64 i = 0; i < n; ++i) {
    double t = b[i];
    for (i64 l = 0; l < i; ++l) t -= L[n * i + l] * b[l];
    b[i] = t / L[n * i + i];
  }
  for (i64 i = n - 1; i >= 0; --i) {
    double t = b[i];
    for (i64 l = i + 1; l < n; ++l) t -= L[n * l + i] * b[l];
    b[i] = t / L[n * i + i];
  }
}

// Why the last PaperControllerStep::step deferred to numpy (a diagnostic).
const char* defer_reason = "";
bool why(const char* reason) {
  defer_reason = reason;
  return false;
}

bool all_finite(const double* x, i64 size) {
  for (i64 i = 0; i < size; ++i) {
    if (!std::isfinite(x[i])) return false;
  }
  return true;
}

// Householder QR of a rows x cols matrix (rows >= cols), for the small least-squares
// problems of the least-distance programs (Lawson & Hanson's NNLS and its polish).
struct HouseholderQr {
  i64 rows = 0, cols = 0;
  std::vector<double> R;                 // cols x cols, upper (row-major)
  std::vector<std::vector<double>> v;    // reflector k acts on entries k.. (v_k, β_k)
  std::vector<double> beta;

  // A is given column by column (A[col * rows + row]); it is overwritten.
  void factor(std::vector<double>& A, i64 r, i64 c) {
    rows = r;
    cols = c;
    R.assign(c * c, 0.0);
    v.assign(c, {});
    beta.assign(c, 0.0);
    for (i64 k = 0; k < c; ++k) {
      double* x = &A[k * r];
      double norm2 = 0.0;
      for (i64 i = k; i < r; ++i) norm2 += x[i] * x[i];
      const double norm = std::sqrt(norm2);
      const double alpha = x[k] > 0 ? -norm : norm;  // R_kk, of the sign that avoids cancellation
      std::vector<double>& vk = v[k];
      vk.assign(x + k, x + r);
      vk[0] -= alpha;
      double vv = 0.0;
      for (double e : vk) vv += e * e;
      beta[k] = vv > 0 ? 2.0 / vv : 0.0;
      R[c * k + k] = norm > 0 ? alpha : 0.0;
      for (i64 j = k + 1; j < c; ++j) {  // apply the reflector to the later columns
        double* y = &A[j * r];
        double t = 0.0;
        for (i64 i = k; i < r; ++i) t += vk[i - k] * y[i];
        t *= beta[k];
        for (i64 i = k; i < r; ++i) y[i] -= t * vk[i - k];
        R[c * k + j] = y[k];
      }
    }
  }
  void apply_qt(double* y) const {  // y (rows) ← Qᵀ y
    for (i64 k = 0; k < cols; ++k) reflect(k, y);
  }
  void apply_q(double* y) const {  // y (rows) ← Q y
    for (i64 k = cols - 1; k >= 0; --k) reflect(k, y);
  }

 private:
  void reflect(i64 k, double* y) const {
    const std::vector<double>& vk = v[k];
    double t = 0.0;
    for (i64 i = k; i < rows; ++i) t += vk[i - k] * y[i];
    t *= beta[k];
    for (i64 i = k; i < rows; ++i) y[i] -= t * vk[i - k];
  }
};

// Non-negative least squares min ‖E u − f‖, u ≥ 0 (Lawson & Hanson, ch. 23, the algorithm
// scipy.optimize.nnls implements), E rows x cols row-major. False when it does not
// converge within 3 cols iterations (scipy's default limit) or a passive set loses rank.
bool nnls(const Mat& E, const std::vector<double>& f, std::vector<double>& u) {
  const i64 M = E.rows, N = E.cols;
  u.assign(N, 0.0);
  std::vector<char> passive(N, 0);
  std::vector<double> w(N), residual(M), z(N), A, y;
  std::vector<i64> cols;
  // Column norms: column j enters when its dual w_j exceeds a rounding-level fraction of
  // ‖E_j‖ ‖f − E u‖ (scale-free; the columns here span ten orders of magnitude).
  std::vector<double> column_norm(N);
  for (i64 j = 0; j < N; ++j) {
    double s = 0.0;
    for (i64 i = 0; i < M; ++i) s += E(i, j) * E(i, j);
    column_norm[j] = std::sqrt(s);
  }
  const double tol = 100.0 * std::numeric_limits<double>::epsilon();
  double residual_norm = 0.0;
  HouseholderQr qr;
  auto dual = [&]() {  // w = Eᵀ (f − E u)
    for (i64 i = 0; i < M; ++i) {
      double t = f[i];
      for (i64 j = 0; j < N; ++j) t -= E(i, j) * u[j];
      residual[i] = t;
    }
    double r2 = 0.0;
    for (i64 i = 0; i < M; ++i) r2 += residual[i] * residual[i];
    residual_norm = std::sqrt(r2);
    for (i64 j = 0; j < N; ++j) {
      double t = 0.0;
      for (i64 i = 0; i < M; ++i) t += E(i, j) * residual[i];
      w[j] = t;
    }
  };
  // z = argmin ‖E_P z − f‖ over the passive columns (0 elsewhere).
  auto passive_solve = [&]() -> bool {
    cols.clear();
    for (i64 j = 0; j < N; ++j) {
      if (passive[j]) cols.push_back(j);
    }
    const i64 p = cols.size();
    if (p > M) return why("nnls: passive set larger than the rows");
    A.resize(M * p);
    for (i64 c = 0; c < p; ++c) {
      for (i64 i = 0; i < M; ++i) A[c * M + i] = E(i, cols[c]);
    }
    qr.factor(A, M, p);
    for (i64 c = 0; c < p; ++c) {  // |R_cc| against its own column's norm (scale-free)
      if (!(std::abs(qr.R[p * c + c]) > 1e-13 * column_norm[cols[c]])) {
        return why("nnls: passive set lost rank");
      }
    }
    y.assign(f.begin(), f.end());
    qr.apply_qt(y.data());
    std::fill(z.begin(), z.end(), 0.0);
    for (i64 c = p - 1; c >= 0; --c) {
      double t = y[c];
      for (i64 l = c + 1; l < p; ++l) t -= qr.R[p * c + l] * z[cols[l]];
      z[cols[c]] = t / qr.R[p * c + c];
    }
    return true;
  };
  dual();
  const i64 max_iterations = 3 * N;
  i64 iterations = 0;
  double f_norm = 0.0;
  for (double e : f) f_norm += e * e;
  f_norm = std::sqrt(f_norm);
  while (true) {
    // Optimal once f is reached (M independent passive columns, or a rounding-level
    // residual: the least-squares minimum 0).
    if (static_cast<i64>(std::count(passive.begin(), passive.end(), 1)) == M ||
        residual_norm <= 1e-15 * f_norm) {
      return true;
    }
    i64 t = -1;
    for (i64 j = 0; j < N; ++j) {
      if (!passive[j] && w[j] > tol * column_norm[j] * residual_norm &&
          (t < 0 || w[j] > w[t])) {
        t = j;
      }
    }
    if (t < 0) return true;  // the KKT conditions hold
    if (++iterations > max_iterations) return why("nnls: iteration limit");
    passive[t] = 1;
    while (true) {
      if (!passive_solve()) return false;
      bool feasible = true;
      for (i64 j : cols) feasible = feasible && z[j] > 0.0;
      if (feasible) break;
      if (++iterations > max_iterations) return why("nnls: iteration limit");
      double step = kInf;  // the largest step towards z that keeps u ≥ 0
      i64 blocking = -1;
      for (i64 j : cols) {
        if (z[j] <= 0.0) {
          const double s = u[j] / (u[j] - z[j]);
          if (s < step) {
            step = s;
            blocking = j;
          }
        }
      }
      for (i64 j : cols) {
        u[j] += step * (z[j] - u[j]);
        if (j == blocking || u[j] <= 0.0) {  // reached its bound: back to the zero set
          u[j] = 0.0;
          passive[j] = 0;
        }
      }
    }
    for (i64 j : cols) u[j] = z[j];
    dual();
  }
}

// x = the minimal-norm solution of B x = h (B p x n row-major, full row rank, p ≤ n),
// x = Bᵀ(B Bᵀ)⁻¹h by a QR factorisation of Bᵀ (numpy.linalg.lstsq's answer for such B).
bool min_norm_solve(const Mat& B, const std::vector<double>& h, std::vector<double>& x) {
  const i64 p = B.rows, n = B.cols;
  if (p > n) return why("least distance: polish rows exceed the unknowns");
  std::vector<double> A(B.a);  // Bᵀ column by column is B row by row
  std::vector<double> row_norm(p);
  for (i64 i = 0; i < p; ++i) {
    double t = 0.0;
    for (i64 j = 0; j < n; ++j) t += B(i, j) * B(i, j);
    row_norm[i] = std::sqrt(t);
  }
  HouseholderQr qr;
  qr.factor(A, n, p);
  for (i64 i = 0; i < p; ++i) {  // |R_ii| against its own row's norm (scale-free)
    if (!(std::abs(qr.R[p * i + i]) > 1e-13 * row_norm[i])) {
      return why("least distance: polish rows lost rank");
    }
  }
  x.assign(n, 0.0);
  for (i64 i = 0; i < p; ++i) {  // Rᵀ y = h
    double t = h[i];
    for (i64 l = 0; l < i; ++l) t -= qr.R[p * l + i] * x[l];
    x[i] = t / qr.R[p * i + i];
  }
  qr.apply_q(x.data());
  return true;
}

// Minimal-norm x with G x ≥ h (least distance programming, Lawson & Hanson ch. 23) as
// core/virtual_surface.py: _least_distance computes it (docs/method.md (M28)), with its
// polish on the active set. False where that function returns None (infeasible, or the
// NNLS fails) and, so that the caller defers to numpy, wherever numpy's answer could
// differ by more than rounding: a decision of its within a factor 10 of its threshold,
// or a program so badly scaled (rows of G spanning many orders of magnitude, as the
// joint-space fallback's for a pair just entering d_c) that LAPACK's rounding,
// ε ‖G‖ ‖x‖, reaches 1e-13: there numpy's own result carries that error and its
// decisions depend on it.
bool least_distance(const Mat& G, const std::vector<double>& h, std::vector<double>& x) {
  const i64 p = G.rows, n = G.cols;
  x.assign(n, 0.0);
  bool any_positive = false;
  for (double e : h) any_positive = any_positive || e > 0.0;
  if (p == 0 || !any_positive) return true;
  Mat E;  // (n + 1) x p: [Gᵀ; hᵀ]
  E.resize(n + 1, p);
  double row_norm = 0.0;  // the largest row norm of G
  for (i64 j = 0; j < p; ++j) {
    double t = 0.0;
    for (i64 i = 0; i < n; ++i) {
      E(i, j) = G(j, i);
      t += G(j, i) * G(j, i);
    }
    row_norm = std::max(row_norm, std::sqrt(t));
    E(n, j) = h[j];
  }
  std::vector<double> f(n + 1, 0.0), u;
  f[n] = 1.0;
  if (!nnls(E, f, u)) return false;
  std::vector<double> r(n + 1);
  for (i64 i = 0; i <= n; ++i) {
    double t = -f[i];
    for (i64 j = 0; j < p; ++j) t += E(i, j) * u[j];
    r[i] = t;
  }
  if (!all_finite(r.data(), n + 1)) return why("least distance: non-finite residual");
  if (r[n] > -1e-11 && r[n] < -1e-13) return why("least distance: feasibility undecided");
  if (r[n] > -1e-12) return why("least distance: infeasible");
  for (i64 i = 0; i < n; ++i) x[i] = -r[i] / r[n];
  // Whether G y ≥ h − relative (1 + |h|) holds, at relative/10 and at 10 relative: -1 at
  // neither, 1 at both, 0 undecided.
  auto meets = [&](const std::vector<double>& y, double relative) {
    bool tight = true, loose = true;
    for (i64 j = 0; j < p; ++j) {
      double t = 0.0;
      for (i64 i = 0; i < n; ++i) t += G(j, i) * y[i];
      const double slack = t - h[j], scale = relative * (1.0 + std::abs(h[j]));
      tight = tight && slack >= -0.1 * scale;
      loose = loose && slack >= -10.0 * scale;
    }
    return tight ? 1 : (loose ? 0 : -1);
  };
  auto badly_scaled = [&](const std::vector<double>& y) {
    double norm = 0.0;
    for (double e : y) norm += e * e;
    return std::numeric_limits<double>::epsilon() * row_norm * std::sqrt(norm) > 1e-10;
  };
  if (badly_scaled(x)) return why("least distance: badly scaled");
  Mat GP;  // the rows with u > 0
  std::vector<double> hP;
  for (i64 j = 0; j < p; ++j) {
    if (u[j] > 0.0) {
      GP.a.insert(GP.a.end(), G.a.begin() + n * j, G.a.begin() + n * (j + 1));
      hP.push_back(h[j]);
    }
  }
  if (!hP.empty()) {
    GP.rows = hP.size();
    GP.cols = n;
    std::vector<double> polished;
    if (!min_norm_solve(GP, hP, polished)) return false;
    const int accept = meets(polished, 1e-12);
    if (accept == 0) {
      // Undecided, numpy may keep either; that matters only if the two differ.
      double diff = 0.0, size = 1.0;
      for (i64 i = 0; i < n; ++i) {
        diff = std::max(diff, std::abs(polished[i] - x[i]));
        size = std::max(size, std::abs(x[i]));
      }
      if (diff > 1e-12 * size) return why("least distance: polish undecided");
    }
    if (accept >= 0) x = polished;
  }
  const int feasible = meets(x, 1e-9);
  if (feasible == 0) return why("least distance: feasibility undecided");
  return feasible > 0 || why("least distance: infeasible");
}

// nnls(E, f) -> u or None: Lawson & Hanson's NNLS above.
py::object nnls_py(const Array& E, const Array& f) {
  require(E.ndim() == 2 && f.ndim() == 1 && f.shape(0) == E.shape(0), "E (M, N), f (M,)");
  Mat M;
  M.rows = E.shape(0);
  M.cols = E.shape(1);
  M.a.assign(E.data(), E.data() + E.size());
  std::vector<double> fv(f.data(), f.data() + f.size()), u;
  if (!nnls(M, fv, u)) return py::none();
  return to_array(u, {M.cols});
}

// least_distance(G, h) -> x or None: the program above on a dense (p, n) G.
py::object least_distance_py(const Array& G, const Array& h) {
  require(G.ndim() == 2 && h.ndim() == 1 && h.shape(0) == G.shape(0), "G (p, n), h (p,)");
  Mat M;
  M.rows = G.shape(0);
  M.cols = G.shape(1);
  M.a.assign(G.data(), G.data() + G.size());
  std::vector<double> hv(h.data(), h.data() + h.size()), x;
  if (!least_distance(M, hv, x)) return py::none();
  return to_array(x, {M.cols});
}

// Flags of PaperControllerStep::step (kClamped, kNonFiniteReference as QpControllerStep).
constexpr int kFallback = 16;  // the virtual surface's joint-space fallback acted
constexpr int kDefer = 32;     // a branch the kernel does not have: run the numpy update

// Below this ratio of λ² to ‖J W^-1/2‖_F² numpy switches to an SVD (pseudo_inverse.py).
constexpr double kNegligibleDamping = 1e-13;
// A remaining normal-velocity deficit below this is met (virtual_surface.py) [m/s].
constexpr double kDeficitTolerance = 1e-12;

struct PaperParameters {
  bool weighted, joint_limits, redirect;
  double rho, alpha, beta, distance_floor, influence_distance, max_weight;  // eqs 10-23
  double damping;                                                           // eq 8
  double critical_distance, restoring_rate, max_redirect_speed, min_redirect_effect;  // eq 24
  double guard_distance, dt, clamp_tolerance;
};

class PaperControllerStep {
 public:
  // Tables: those of QpControllerStep; target_start (np + 1), target_descriptor and
  // target_sign: pair j's redirect targets are entries target_start[j] .. [j + 1] - 1;
  // params: a dict of the PaperParameters fields by name.
  PaperControllerStep(const Index& order, const Index& parent, const Array& X_PF,
                      const Array& X_MC, const Index& kind, const Index& q_index,
                      const Array& axis, const Array& local, const Index& local_body,
                      const Index& prismatic, const Array& support, const Index& task_body,
                      const Index& side_body, const Array& side_X_BG, const Array& q_min,
                      const Array& q_max, const Array& qdot_max, const Array& gains,
                      const Index& target_start, const Index& target_descriptor,
                      const Index& target_sign, const py::dict& params)
      : order_(copy_of(order)), parent_(copy_of(parent)), X_PF_(copy_of(X_PF)),
        X_MC_(copy_of(X_MC)), kind_(copy_of(kind)), q_index_(copy_of(q_index)),
        axis_(copy_of(axis)), local_(copy_of(local)), local_body_(copy_of(local_body)),
        prismatic_(copy_of(prismatic)), support_(copy_of(support)),
        task_body_(copy_of(task_body)), side_body_(copy_of(side_body)),
        side_X_BG_(copy_of(side_X_BG)),
        q_min_(q_min.data(), q_min.data() + q_min.size()),
        q_max_(q_max.data(), q_max.data() + q_max.size()),
        qdot_max_(qdot_max.data(), qdot_max.data() + qdot_max.size()),
        gains_(gains.data(), gains.data() + gains.size()),
        target_start_(target_start.data(), target_start.data() + target_start.size()),
        target_descriptor_(target_descriptor.data(),
                           target_descriptor.data() + target_descriptor.size()),
        target_sign_(target_sign.data(), target_sign.data() + target_sign.size()) {
    auto get = [&params](const char* name) { return params[name].cast<double>(); };
    auto flag = [&params](const char* name) { return params[name].cast<bool>(); };
    c_ = {flag("weighted"), flag("use_joint_limits"), flag("redirect"), get("rho"),
          get("alpha"), get("beta"), get("distance_floor"), get("influence_distance"),
          get("max_weight"), get("damping"), get("critical_distance"), get("restoring_rate"),
          get("max_redirect_speed"), get("min_redirect_effect"), get("guard_distance"),
          get("dt"), get("clamp_tolerance")};
    tree_ = tree_view(order_, parent_, X_PF_, X_MC_, kind_, q_index_, axis_);
    axes_ = axis_view(tree_.nb, local_, local_body_, prismatic_, support_, task_body_,
                      side_body_, side_X_BG_);
    n_ = axes_.nv;
    check_tree(tree_, n_);
    const i64 n = n_, nt = axes_.nt;
    require(static_cast<i64>(q_min_.size()) == n && static_cast<i64>(q_max_.size()) == n,
            "q_min, q_max: (n,)");
    for (i64 i = 0; i < n; ++i) require(q_min_[i] < q_max_[i], "q_min < q_max");
    require(qdot_max_.empty() || static_cast<i64>(qdot_max_.size()) == n,
            "qdot_max: (n,) or empty");
    require(static_cast<i64>(gains_.size()) == 3 * nt, "gains: (3 nt,)");
    require(static_cast<i64>(target_start_.size()) == axes_.num_pairs + 1 &&
                target_start_.front() == 0 &&
                target_start_.back() == static_cast<i64>(target_descriptor_.size()) &&
                target_sign_.size() == target_descriptor_.size(),
            "target_start (np + 1,), target_descriptor and target_sign (its last entry,)");
    for (i64 j = 0; j < axes_.num_pairs; ++j) {
      require(target_start_[j] <= target_start_[j + 1], "target_start: non-decreasing");
    }
    for (size_t e = 0; e < target_descriptor_.size(); ++e) {
      require(target_descriptor_[e] >= 0 && target_descriptor_[e] < nt &&
                  (target_sign_[e] == 1 || target_sign_[e] == -1),
              "targets: descriptor in [0, nt), sign +1 or -1");
    }
    require(c_.dt > 0 && c_.damping > 0 && c_.critical_distance > 0, "dt, damping, d_c > 0");
    // Eq 18 below the distance floor: its first-order extension from the floor
    // (core/collision_weighting.py: collision_potential_derivative), constants of it.
    const double fl = c_.distance_floor;
    p_floor_ = c_.rho * std::exp(-c_.alpha * fl) * std::pow(fl, -c_.beta);
    curvature_ =
        p_floor_ * (std::pow(c_.beta / fl + c_.alpha, 2.0) + c_.beta / std::pow(fl, 2.0));
    X_.resize(16 * tree_.nb);
  }

  // One update: q (n,); x_ref, x_dot_ref (3 nt,); the close pairs of Drake's query as
  // QpControllerStep::step takes them; history_H (1 + n,) and history_P (np (1 + n),) the
  // Δ-rule state of ConstrainedClik (a valid flag, then |∂H/∂q| or |∂P_j/∂q|). Returns
  // (flags, q_next, qdot, error, w, history_H, history_P); with kDefer in flags the
  // rest is None and the caller runs the numpy update.
  py::tuple step(const Array& q, const Array& x_ref, const Array& x_dot_ref,
                 const Index& active, const Index& swapped, const Array& p_ACa,
                 const Array& nhat, const Array& distance, const Array& history_H,
                 const Array& history_P) {
    const i64 k = active.size();
    require(swapped.size() == k && distance.size() == k && p_ACa.size() == 3 * k &&
                nhat.size() == 3 * k, "pairs: active, swapped, distance (k,); p_ACa, nhat (k, 3)");
    packed_.pack(axes_.num_pairs, k, active.data(), swapped.data(), p_ACa.data(), nhat.data(),
                 distance.data());
    return run(q, x_ref, x_dot_ref, history_H, history_P);
  }

  // step with the close pairs' query made here, on `query` (the scene graph's QueryObject
  // at q, or a callable that returns it), by `pairs` (PairQueries::query, pairs closer
  // than query_distance; those closer than jacobian_distance act), written in place, e.g.
  // into the views of the controller's next state: q_next, qdot (n,), error (3 nt,),
  // distance (np,: every pair's distance capped at query_distance), w (n,), next_H,
  // next_P (as history_H, history_P). Returns the flags; with kDefer the outputs but
  // distance are incomplete and the caller runs the numpy update (which writes all of
  // them).
  int step_query(const Array& q, const Array& x_ref, const Array& x_dot_ref,
                 const py::object& query, PairQueries& pairs, double jacobian_distance,
                 double query_distance, const Array& history_H, const Array& history_P,
                 py::array q_next, py::array qdot, py::array error, py::array distance,
                 py::array w, py::array next_H, py::array next_P) {
    const i64 n = n_, np_ = axes_.num_pairs;
    require(q.size() == n, "q: (n,)");
    require(pairs.num_pairs() == np_, "pairs: the model's checked pairs");
    Into into{writable(q_next, n, "q_next: writable float64 (n,)"),
              writable(qdot, n, "qdot: writable float64 (n,)"),
              writable(error, 3 * axes_.nt, "error: writable float64 (3 nt,)"),
              writable(w, n, "w: writable float64 (n,)"),
              writable(next_H, 1 + n, "next_H: writable float64 (1 + n,)"),
              writable(next_P, np_ * (1 + n), "next_P: writable float64 (np (1 + n),)")};
    double* distance_out = writable(distance, np_, "distance: writable float64 (np,)");
    forward_kinematics(tree_, q.data(), X_.data());
    pairs.query(X_.data(), tree_.nb, query, jacobian_distance, query_distance, distance_out,
                &close_);
    packed_.pack(np_, close_);
    return run(q, x_ref, x_dot_ref, history_H, history_P, &into)[0].cast<int>();
  }

 private:
  // Where run() writes its results instead of new arrays (the body poses X_ of q are then
  // already computed).
  struct Into {
    double *q_next, *qdot, *error, *w, *hist_H, *hist_P;
  };

  // The update on the close pairs in packed_ (see step).
  py::tuple run(const Array& q, const Array& x_ref, const Array& x_dot_ref,
                const Array& history_H, const Array& history_P, const Into* into = nullptr) {
    const i64 n = n_, nt = axes_.nt, m = 3 * nt, np_ = axes_.num_pairs;
    require(q.size() == n, "q: (n,)");
    require(x_ref.size() == m && x_dot_ref.size() == m, "x_ref, x_dot_ref: (3 nt,)");
    require(history_H.size() == 1 + n && history_P.size() == np_ * (1 + n),
            "history_H (1 + n,), history_P (np (1 + n),)");
    const i64 k = packed_.active.size();
    defer_reason = "";
    auto deferred = [](const char* reason = nullptr) {
      if (reason != nullptr) defer_reason = reason;
      return py::make_tuple(kDefer, py::none(), py::none(), py::none(), py::none(),
                            py::none(), py::none());
    };
    const double* qd = q.data();
    if (into == nullptr) forward_kinematics(tree_, qd, X_.data());
    world_kinematics_into(axes_, X_.data(), k, packed_.active.data(), packed_.swapped.data(),
                          packed_.p_ACa.data(), packed_.nhat.data(), packed_.distance.data(), kin_);
    const double* J = kin_.J_task.data();  // (m, n)
    const double* G = kin_.gradient.data();  // (k, n) ∂d_j/∂q (M14)
    const double* d = packed_.distance.data();
    // Task error (M5) and reference velocity with the non-finite-reference rule of
    // ConstrainedClik._step_kinematics.
    int flags = 0;
    Array error_out = into ? Array() : Array(m);
    double* error = into ? into->error : error_out.mutable_data();
    xdr_.resize(m);
    for (i64 t = 0; t < nt; ++t) {
      bool position_ok = true, velocity_ok = true;
      for (int c = 0; c < 3; ++c) {
        position_ok = position_ok && std::isfinite(x_ref.data()[3 * t + c]);
        velocity_ok = velocity_ok && std::isfinite(x_dot_ref.data()[3 * t + c]);
      }
      if (!(position_ok && velocity_ok)) flags |= kNonFiniteReference;
      for (int c = 0; c < 3; ++c) {
        const i64 r = 3 * t + c;
        error[r] = position_ok ? x_ref.data()[r] - kin_.p_task[r] : 0.0;
        xdr_[r] = (position_ok && velocity_ok) ? x_dot_ref.data()[r] : 0.0;
      }
    }
    // clik_step's guard: non-finite inputs give its zero result (numpy).
    if (!all_finite(qd, n) || !all_finite(J, m * n) || !all_finite(xdr_.data(), m) ||
        !all_finite(error, m) || !all_finite(d, k) || !all_finite(G, k * n) ||
        !all_finite(kin_.n_BA.data(), 3 * k)) {
      return deferred("non-finite input");
    }
    // W (eqs 9-23) and the next Δ-rule history.
    Array w_out = into ? Array() : Array(n);
    Array hist_H_out = into ? Array() : Array(1 + n);
    Array hist_P_out = into ? Array() : Array(np_ * (1 + n));
    double* w = into ? into->w : w_out.mutable_data();
    double* hist_H = into ? into->hist_H : hist_H_out.mutable_data();
    double* hist_P = into ? into->hist_P : hist_P_out.mutable_data();
    std::fill(hist_H, hist_H + 1 + n, 0.0);
    std::fill(hist_P, hist_P + np_ * (1 + n), 0.0);
    if (c_.weighted) {
      joint_weights(qd, G, d, k, history_H.data(), history_P.data(), w, hist_H, hist_P);
    } else {
      std::fill(w, w + n, 1.0);
    }
    // Eq 7 or eq 24 (M23), then the joint-velocity limit (M31)-(M33).
    const double lam = c_.damping;  // damping_schedule with max_damping = 0
    bool fallback = false;
    qdot_.resize(n);
    v_.resize(m);
    bool redirected = false;
    if (c_.redirect) {
      for (i64 i = 0; i < k; ++i) redirected = redirected || d[i] < c_.critical_distance;
    }
    if (redirected) {
      if (!virtual_surface(J, G, d, k, w, lam, error, fallback)) return deferred();
    } else {  // eq 7 with eq 8's J*_W: q̇ = J*_W (ẋ_r + K e)
      xdr_used_.assign(xdr_.begin(), xdr_.end());
      gain_scale_.assign(m, 1.0);
      for (i64 r = 0; r < m; ++r) v_[r] = xdr_[r] + gains_[r] * error[r];
      all_columns();
      if (!solve_weighted_damped(J, m, n, w, lam, v_.data(), qdot_.data())) return deferred();
    }
    if (!all_finite(qdot_.data(), n)) return deferred();
    if (!qdot_max_.empty() && !limit_velocity(J, G, d, k, w, lam, error, fallback)) {
      return deferred();
    }
    if (!all_finite(qdot_.data(), n) || !all_finite(w, n) ||
        !all_finite(xdr_used_.data(), m) || !all_finite(gain_scale_.data(), m)) {
      return deferred();  // clik_step's zero result for a non-finite result (numpy)
    }
    // _finish_step (M34): uniform limit, q ← q + Δt q̇, clamp to the joint limits.
    if (!qdot_max_.empty()) uniform_limit(qdot_.data(), qdot_.data());
    Array q_next_out = into ? Array() : Array(n);
    Array qdot_out = into ? Array() : Array(n);
    double* q_next = into ? into->q_next : q_next_out.mutable_data();
    double* qdot = into ? into->qdot : qdot_out.mutable_data();
    bool clamped = false;
    for (i64 i = 0; i < n; ++i) {
      const double free = qd[i] + c_.dt * qdot_[i];
      const double held = std::min(std::max(free, q_min_[i]), q_max_[i]);
      clamped = clamped || std::abs(held - free) > c_.clamp_tolerance;
      q_next[i] = held;
      qdot[i] = (held - qd[i]) / c_.dt;
    }
    if (clamped) flags |= kClamped;
    if (fallback) flags |= kFallback;
    return py::make_tuple(flags, q_next_out, qdot_out, error_out, w_out, hist_H_out,
                          hist_P_out);
  }


  // ∂H/∂q_i of eq 9 (Chan & Dubey) with the C¹ extension within LIMIT_MARGIN of a limit
  // (core/joint_limit_weighting.py: joint_limit_gradient); 0 for an infinite limit.
  static double joint_limit_gradient(double q, double lo, double hi) {
    if (!(std::isfinite(lo) && std::isfinite(hi))) return 0.0;
    const double eps = 1e-6 * (hi - lo);  // LIMIT_MARGIN
    const double qe = std::min(std::max(q, lo + eps), hi - eps);
    const double a = hi - qe, b = qe - lo;
    const double R2 = (hi - lo) * (hi - lo);
    const double f = R2 * (2.0 * qe - hi - lo) / (4.0 * a * a * b * b);
    const double df = R2 / 4.0 *
                      (2.0 / (a * a * b * b) +
                       (2.0 * qe - hi - lo) *
                           (2.0 / (std::pow(a, 3.0) * b * b) - 2.0 / (a * a * std::pow(b, 3.0))));
    const double g = f + df * (q - qe);
    return std::min(std::max(g, -1e300), 1e300);  // GRADIENT_CAP
  }

  // ∂P/∂d of eq 18 at distance d, with its first-order extension below the floor.
  double collision_slope(double d) const {
    const double fl = c_.distance_floor;
    if (d < fl) return -p_floor_ * (c_.beta / fl + c_.alpha) - curvature_ * (fl - d);
    return -c_.rho * std::exp(-c_.alpha * d) * std::pow(d, -c_.beta) * (c_.beta / d + c_.alpha);
  }

  // The composite W of eqs 10, 16, 21-23 with the "gradient_change" Δ rule
  // (core/methods/weighting.py: joint_weights), and the history the rule keeps.
  void joint_weights(const double* q, const double* G, const double* d, i64 k,
                     const double* history_H, const double* history_P, double* w,
                     double* hist_H, double* hist_P) {
    const i64 n = n_;
    w_jl_.assign(n, 1.0);
    if (c_.joint_limits) {  // eqs 9-10
      const bool has_previous = history_H[0] > 0;
      hist_H[0] = 1.0;
      for (i64 i = 0; i < n; ++i) {
        const double g = std::abs(joint_limit_gradient(q[i], q_min_[i], q_max_[i]));
        const bool toward = !has_previous || g - history_H[1 + i] >= 0.0;
        w_jl_[i] = toward ? 1.0 + g : 1.0;
        hist_H[1 + i] = g;
      }
    }
    // Eqs 16, 20-21: W_COL_j per pair from |∂P_j/∂q| = |∂P/∂d ∂d_j/∂q| against the
    // pair's own history (none counts as approaching); the sum of the near pairs' W_COL_j.
    col_sum_.assign(n, 0.0);
    i64 near = 0;
    for (i64 j = 0; j < k; ++j) {
      const double slope = collision_slope(d[j]);
      const i64 row = packed_.active[j];
      const double* previous = history_P + (1 + n) * row;
      const bool has_previous = previous[0] > 0;
      double* next = hist_P + (1 + n) * row;
      next[0] = 1.0;
      const bool is_near = d[j] <= c_.influence_distance;
      near += is_near;
      for (i64 i = 0; i < n; ++i) {
        const double g = std::abs(slope * G[n * j + i]);
        const double prev = has_previous ? previous[1 + i] : 0.0;
        next[1 + i] = g;
        if (is_near) col_sum_[i] += g - prev >= 0.0 ? 1.0 + g : 1.0;
      }
    }
    // Eqs 22-23: W = a W_JL + (1 − a) W_COL, a = 1/(N_c + 1), the N_c − k far pairs at I;
    // capped at max_weight.
    const i64 N_c = axes_.num_pairs;
    if (N_c == 0) {
      for (i64 i = 0; i < n; ++i) w[i] = std::min(w_jl_[i], c_.max_weight);
      return;
    }
    const double a = 1.0 / static_cast<double>(N_c + 1);
    for (i64 i = 0; i < n; ++i) {
      const double w_col = (col_sum_[i] + static_cast<double>(N_c - near)) / N_c;
      w[i] = std::min(a * w_jl_[i] + (1.0 - a) * w_col, c_.max_weight);
    }
  }

  void all_columns() {
    cols_.resize(n_);
    std::iota(cols_.begin(), cols_.end(), i64{0});
  }

  // y = J*_W b over the columns cols_ of J (m x n): eq 8 on Ĵ = J W^-1/2, the smaller
  // normal system Cholesky-factored (core/pseudo_inverse.py: solve_weighted_damped).
  // False where numpy uses its SVD (a negligible damping or a failed factorisation).
  bool solve_weighted_damped(const double* J, i64 m, i64 n, const double* w, double lam,
                             const double* b, double* y) {
    const i64 nf = cols_.size();
    if (m == 0 || nf == 0) {
      std::fill(y, y + nf, 0.0);
      return true;
    }
    scale_.resize(nf);
    Jh_.resize(m * nf);
    double frobenius = 0.0;
    for (i64 c = 0; c < nf; ++c) scale_[c] = 1.0 / std::sqrt(w[cols_[c]]);
    for (i64 r = 0; r < m; ++r) {
      for (i64 c = 0; c < nf; ++c) {
        const double e = J[n * r + cols_[c]] * scale_[c];
        Jh_[nf * r + c] = e;
        frobenius += e * e;
      }
    }
    const double lam2 = lam * lam;
    if (lam == 0.0 || lam2 <= kNegligibleDamping * frobenius) {
      return why("damped solve: negligible damping (SVD)");
    }
    if (m <= nf) {  // (Ĵ Ĵᵀ + λ² I) z = b, y = Ĵᵀ z
      normal_rows(m, nf, lam2);
      if (!cholesky(N_, m)) return false;
      z_.assign(b, b + m);
      cholesky_solve(N_, m, z_.data());
      for (i64 c = 0; c < nf; ++c) {
        double t = 0.0;
        for (i64 r = 0; r < m; ++r) t += Jh_[nf * r + c] * z_[r];
        y[c] = t;
      }
    } else {  // (Ĵᵀ Ĵ + λ² I) y = Ĵᵀ b
      normal_columns(m, nf, lam2);
      if (!cholesky(N_, nf)) return false;
      for (i64 c = 0; c < nf; ++c) {
        double t = 0.0;
        for (i64 r = 0; r < m; ++r) t += Jh_[nf * r + c] * b[r];
        y[c] = t;
      }
      cholesky_solve(N_, nf, y);
    }
    if (!all_finite(y, nf)) return false;
    for (i64 c = 0; c < nf; ++c) y[c] *= scale_[c];
    return true;
  }

  // N_ = Ĵ Ĵᵀ + λ² I (m x m) or Ĵᵀ Ĵ + λ² I (nf x nf) of Jh_ (m x nf).
  void normal_rows(i64 m, i64 nf, double lam2) {
    N_.assign(m * m, 0.0);
    for (i64 i = 0; i < m; ++i) {
      for (i64 j = 0; j <= i; ++j) {
        double t = 0.0;
        for (i64 c = 0; c < nf; ++c) t += Jh_[nf * i + c] * Jh_[nf * j + c];
        N_[m * i + j] = N_[m * j + i] = t;
      }
      N_[m * i + i] += lam2;
    }
  }
  void normal_columns(i64 m, i64 nf, double lam2) {
    N_.assign(nf * nf, 0.0);
    for (i64 i = 0; i < nf; ++i) {
      for (i64 j = 0; j <= i; ++j) {
        double t = 0.0;
        for (i64 r = 0; r < m; ++r) t += Jh_[nf * r + i] * Jh_[nf * r + j];
        N_[nf * i + j] = N_[nf * j + i] = t;
      }
      N_[nf * i + i] += lam2;
    }
  }

  // J* (n x m) of eq 8 (core/pseudo_inverse.py: weighted_damped_pinv), into J_star_.
  bool weighted_damped_pinv(const double* J, i64 m, i64 n, const double* w, double lam) {
    all_columns();
    J_star_.resize(n, m);
    scale_.resize(n);
    Jh_.resize(m * n);
    double frobenius = 0.0;
    for (i64 c = 0; c < n; ++c) scale_[c] = 1.0 / std::sqrt(w[c]);
    for (i64 r = 0; r < m; ++r) {
      for (i64 c = 0; c < n; ++c) {
        const double e = J[n * r + c] * scale_[c];
        Jh_[n * r + c] = e;
        frobenius += e * e;
      }
    }
    const double lam2 = lam * lam;
    if (lam == 0.0 || lam2 <= kNegligibleDamping * frobenius) {
      return why("damped pinv: negligible damping (SVD)");
    }
    if (m <= n) {  // Ĵ* = ((Ĵ Ĵᵀ + λ² I)^-1 Ĵ)ᵀ
      normal_rows(m, n, lam2);
      if (!cholesky(N_, m)) return false;
      z_.resize(m);
      for (i64 c = 0; c < n; ++c) {
        for (i64 r = 0; r < m; ++r) z_[r] = Jh_[n * r + c];
        cholesky_solve(N_, m, z_.data());
        for (i64 r = 0; r < m; ++r) J_star_(c, r) = z_[r];
      }
    } else {  // Ĵ* = (Ĵᵀ Ĵ + λ² I)^-1 Ĵᵀ
      normal_columns(m, n, lam2);
      if (!cholesky(N_, n)) return false;
      z_.resize(n);
      for (i64 r = 0; r < m; ++r) {
        for (i64 c = 0; c < n; ++c) z_[c] = Jh_[n * r + c];
        cholesky_solve(N_, n, z_.data());
        for (i64 c = 0; c < n; ++c) J_star_(c, r) = z_[c];
      }
    }
    if (!all_finite(J_star_.a.data(), n * m)) return false;
    for (i64 c = 0; c < n; ++c) {
      for (i64 r = 0; r < m; ++r) J_star_(c, r) *= scale_[c];
    }
    return true;
  }

  // Eq 24, q̇ = J*_W (ẋ_r' + K' e) + δ (core/virtual_surface.py: virtual_surface_velocity,
  // steps 1-5 of its docstring; docs/method.md (M23)-(M29)), into qdot_, xdr_used_ and
  // gain_scale_. False: defer to numpy.
  bool virtual_surface(const double* J, const double* G, const double* d, i64 k,
                       const double* w, double lam, const double* error, bool& fallback) {
    const i64 n = n_, m = 3 * axes_.nt, nt = axes_.nt;
    const double d_c = c_.critical_distance;
    const double kappa = std::min(c_.restoring_rate, 1.0 / c_.dt);
    if (!weighted_damped_pinv(J, m, n, w, lam)) return false;
    // Step 1 (M24): blend s_j = S(clip((d_c − d_j)/(d_c/2), 0, 1)), S(t) = 3t² − 2t³.
    s_.resize(k);
    idx_.clear();
    for (i64 j = 0; j < k; ++j) {
      const double t = std::min(std::max((d_c - d[j]) / (0.5 * d_c), 0.0), 1.0);
      s_[j] = t * t * (3.0 - 2.0 * t);
      if (s_[j] > 0.0) idx_.push_back(j);
    }
    const i64 ka = idx_.size();
    if (ka == 0) {  // no pair active: eq 7 with J*
      xdr_used_.assign(xdr_.begin(), xdr_.end());
      gain_scale_.assign(m, 1.0);
      for (i64 r = 0; r < m; ++r) v_[r] = xdr_[r] + gains_[r] * error[r];
      multiply_J_star(v_.data(), qdot_.data());
      return true;
    }
    // Step 2 (M25): K' = diag(γ) K, γ_l = 1 − max over the pairs redirecting l of s_j.
    std::vector<double>& gamma = gamma_;
    gamma.assign(nt, 0.0);  // the max of s first
    for (i64 j = 0; j < k; ++j) {
      const i64 pair = packed_.active[j];
      for (i64 e = target_start_[pair]; e < target_start_[pair + 1]; ++e) {
        const i64 l = target_descriptor_[e];
        gamma[l] = std::max(gamma[l], s_[j]);
      }
    }
    gain_scale_.resize(m);
    for (i64 l = 0; l < nt; ++l) {
      for (int c = 0; c < 3; ++c) gain_scale_[3 * l + c] = 1.0 - gamma[l];
    }
    for (i64 r = 0; r < m; ++r) v_[r] = xdr_[r] + gain_scale_[r] * gains_[r] * error[r];
    // Step 3 (M26): v_n = g_jᵀ J* v', t_j, b_j = t_j − v_n,j over the active pairs.
    multiply_J_star(v_.data(), work_n_);
    v_n_.resize(ka);
    target_.resize(ka);
    b_.resize(ka);
    for (i64 a = 0; a < ka; ++a) {
      const i64 j = idx_[a];
      double t = 0.0;
      for (i64 i = 0; i < n; ++i) t += G[n * j + i] * work_n_[i];
      v_n_[a] = t;
      target_[a] = (1.0 - s_[j]) * std::min(0.0, t) +
                   s_[j] * kappa * std::max(0.0, 0.5 * d_c - d[j]);
      b_[a] = target_[a] - t;
    }
    // Step 4 (M27): redirect directions u_j (m x ka columns) and A = G J* U.
    U_.resize(m, ka);
    for (i64 a = 0; a < ka; ++a) {
      const i64 j = idx_[a];
      const i64 pair = packed_.active[j];
      const i64 count = target_start_[pair + 1] - target_start_[pair];
      const double* normal = &kin_.n_BA[3 * j];
      const double norm = std::sqrt(normal[0] * normal[0] + normal[1] * normal[1] +
                                    normal[2] * normal[2]);
      if (count == 0 || !(norm > 0.0)) continue;
      for (i64 e = target_start_[pair]; e < target_start_[pair + 1]; ++e) {
        const i64 l = target_descriptor_[e];
        for (int c = 0; c < 3; ++c) {
          U_(3 * l + c, a) += target_sign_[e] * (normal[c] / norm) / count;
        }
      }
    }
    A_.resize(ka, ka);
    JU_.resize(n, ka);  // J* U
    for (i64 i = 0; i < n; ++i) {
      for (i64 a = 0; a < ka; ++a) {
        double t = 0.0;
        for (i64 r = 0; r < m; ++r) t += J_star_(i, r) * U_(r, a);
        JU_(i, a) = t;
      }
    }
    for (i64 p = 0; p < ka; ++p) {
      for (i64 a = 0; a < ka; ++a) {
        double t = 0.0;
        for (i64 i = 0; i < n; ++i) t += G[n * idx_[p] + i] * JU_(i, a);
        A_(p, a) = t;
      }
    }
    // Step 4 (M28): the redirect speeds c over the servable pairs (A_jj > min effect),
    // min Σ c_j²/s_j s.t. A_ii c_i + s_i Σ_{j≠i} A_ij c_j ≥ b_i, c ≥ 0, as the
    // least-distance program in y = c/√s.
    c_act_.assign(ka, 0.0);
    servable_.clear();
    bool needed = false;
    for (i64 a = 0; a < ka; ++a) {
      if (A_(a, a) > c_.min_redirect_effect) {
        servable_.push_back(a);
        needed = needed || b_[a] > 0.0;
      }
    }
    if (needed) {
      const i64 ks = servable_.size();
      Mat& C = C_;
      C.resize(2 * ks, ks);
      h_.assign(2 * ks, 0.0);
      for (i64 p = 0; p < ks; ++p) {
        const i64 ip = servable_[p];
        const double s_p = s_[idx_[ip]];
        for (i64 q = 0; q < ks; ++q) {
          const i64 iq = servable_[q];
          const double coupled = p == q ? A_(ip, iq) : A_(ip, iq) * s_p;
          C(p, q) = coupled * std::sqrt(s_[idx_[iq]]);
        }
        C(ks + p, p) = 1.0;
        h_[p] = b_[ip];
      }
      if (!least_distance(C, h_, y_)) return false;  // numpy: its NNLS compromise
      for (i64 p = 0; p < ks; ++p) {
        const i64 ip = servable_[p];
        c_act_[ip] = std::min(std::max(std::sqrt(s_[idx_[ip]]) * y_[p], 0.0),
                              c_.max_redirect_speed);
      }
    }
    // ẋ_r' = ẋ_r + U c, q̇ = J* (ẋ_r' + K' e) (eq 24).
    xdr_used_.assign(xdr_.begin(), xdr_.end());
    for (i64 r = 0; r < m; ++r) {
      double t = 0.0;
      for (i64 a = 0; a < ka; ++a) t += U_(r, a) * c_act_[a];
      xdr_used_[r] += t;
    }
    for (i64 r = 0; r < m; ++r) v_[r] = xdr_used_[r] + gain_scale_[r] * gains_[r] * error[r];
    multiply_J_star(v_.data(), qdot_.data());
    // Step 5 (M29): the joint-space fallback for the remaining deficits.
    remaining_.resize(ka);
    needs_.assign(ka, 0);
    bool any_needs = false;
    for (i64 p = 0; p < ka; ++p) {
      const double own = A_(p, p) * c_act_[p];
      double row = 0.0;
      for (i64 a = 0; a < ka; ++a) row += A_(p, a) * c_act_[a];
      const double cross = row - own;
      remaining_[p] = target_[p] - (v_n_[p] + own + s_[idx_[p]] * cross);
      needs_[p] = remaining_[p] > kDeficitTolerance * (1.0 + std::abs(target_[p]));
      any_needs = any_needs || needs_[p];
    }
    if (any_needs) {
      fallback = true;
      if (!joint_correction(G, w)) return false;
    }
    return true;
  }

  void multiply_J_star(const double* v, double* out) {
    const i64 n = n_, m = 3 * axes_.nt;
    for (i64 i = 0; i < n; ++i) {
      double t = 0.0;
      for (i64 r = 0; r < m; ++r) t += J_star_(i, r) * v[r];
      out[i] = t;
    }
  }
  void multiply_J_star(const double* v, std::vector<double>& out) {
    out.resize(n_);
    multiply_J_star(v, out.data());
  }

  // Step 5's δ = W^-1 Gᵀ μ (core/virtual_surface.py: _joint_correction; (M29)), added to
  // qdot_. False: defer (a zero gradient that needs correcting, a failed factorisation or
  // an infeasible program, where numpy warns and uses least squares).
  bool joint_correction(const double* G, const double* w) {
    const i64 n = n_, ka = idx_.size();
    w_inv_sqrt_.resize(n);
    for (i64 i = 0; i < n; ++i) w_inv_sqrt_[i] = 1.0 / std::sqrt(w[i]);
    usable_.clear();  // rows of G W^-1/2 with a non-zero gradient
    for (i64 p = 0; p < ka; ++p) {
      double t = 0.0;
      for (i64 i = 0; i < n; ++i) {
        const double e = G[n * idx_[p] + i] * w_inv_sqrt_[i];
        t += e * e;
      }
      if (t > 1e-24) {
        usable_.push_back(p);
      } else if (needs_[p]) {
        return why("joint correction: zero gradient");
      }
    }
    const i64 ku = usable_.size();
    if (ku == 0) return true;
    Gu_.resize(ku, n);
    for (i64 p = 0; p < ku; ++p) {
      for (i64 i = 0; i < n; ++i) Gu_(p, i) = G[n * idx_[usable_[p]] + i] * w_inv_sqrt_[i];
    }
    Mat& M = M_;  // G W^-1 Gᵀ
    M.resize(ku, ku);
    double trace = 0.0;
    for (i64 p = 0; p < ku; ++p) {
      for (i64 q = 0; q < ku; ++q) {
        double t = 0.0;
        for (i64 i = 0; i < n; ++i) t += Gu_(p, i) * Gu_(q, i);
        M(p, q) = t;
      }
      trace += M(p, p);
    }
    // Q = M + diag(M_jj (1 − s_j)/s_j), Q + εI = L Lᵀ, R = Lᵀ; x = R μ turns the cost
    // μᵀQμ into ‖x‖².
    const double eps = 1e-12 * std::max(trace / ku, 1e-300);
    std::vector<double>& L = L_;
    L.assign(M.a.begin(), M.a.end());
    for (i64 p = 0; p < ku; ++p) {
      const double s_cost = std::max(s_[idx_[usable_[p]]], 1e-12);
      L[ku * p + p] += M(p, p) * (1.0 - s_cost) / s_cost;
      L[ku * p + p] += eps;
    }
    if (!cholesky(L, ku)) return why("joint correction: Cholesky failed");
    Mat& R_inv = R_inv_;  // (Lᵀ)^-1, upper: column c solves Lᵀ x = e_c
    R_inv.resize(ku, ku);
    for (i64 col = 0; col < ku; ++col) {
      for (i64 i = col; i >= 0; --i) {
        double t = i == col ? 1.0 : 0.0;
        for (i64 l = i + 1; l <= col; ++l) t -= L[ku * l + i] * R_inv(l, col);
        R_inv(i, col) = t / L[ku * i + i];
      }
    }
    Mat& C = C_;  // [coupled(M, s) R^-1; R^-1]
    C.resize(2 * ku, ku);
    h_.assign(2 * ku, 0.0);
    for (i64 p = 0; p < ku; ++p) {
      const double s_p = s_[idx_[usable_[p]]];
      for (i64 col = 0; col < ku; ++col) {
        double t = 0.0;
        for (i64 q = 0; q < ku; ++q) t += (p == q ? M(p, q) : M(p, q) * s_p) * R_inv(q, col);
        C(p, col) = t;
        C(ku + p, col) = R_inv(p, col);
      }
      h_[p] = remaining_[usable_[p]];
    }
    if (!least_distance(C, h_, y_)) return false;
    mu_.resize(ku);
    for (i64 p = 0; p < ku; ++p) {
      double t = 0.0;
      for (i64 q = 0; q < ku; ++q) t += R_inv(p, q) * y_[q];
      mu_[p] = std::max(t, 0.0);
    }
    for (i64 i = 0; i < n; ++i) {
      double t = 0.0;
      for (i64 p = 0; p < ku; ++p) t += Gu_(p, i) * mu_[p];
      qdot_[i] += w_inv_sqrt_[i] * t;
    }
    return true;
  }

  // core/clik.py: limit_joint_velocity, q̇ scaled by min(1, min_i q̇_max,i/|q̇_i|) (M31).
  void uniform_limit(const double* qdot, double* out) const {
    const i64 n = n_;
    double scale = kInf;
    bool over = false;
    for (i64 i = 0; i < n; ++i) {
      const double speed = std::abs(qdot[i]);
      if (speed > qdot_max_[i]) {
        over = true;
        scale = std::min(scale, qdot_max_[i] / speed);
      }
    }
    for (i64 i = 0; i < n; ++i) out[i] = over ? qdot[i] * scale : qdot[i];
  }

  // Method.limit_velocity (M33): saturate the over-limit joints and re-solve the task on
  // the others (core/clik.py: saturate_joint_velocity, M32), unless the uniformly scaled
  // q̇ is needed to keep a pair inside the guard distance from approaching faster (or the
  // fallback acted). Works on qdot_. False: defer.
  bool limit_velocity(const double* J, const double* G, const double* d, i64 k,
                      const double* w, double lam, const double* error, bool fallback) {
    const i64 n = n_, m = 3 * axes_.nt;
    bool within = true;
    for (i64 i = 0; i < n; ++i) within = within && std::abs(qdot_[i]) <= qdot_max_[i];
    if (within) return true;
    uniform_.resize(n);
    uniform_limit(qdot_.data(), uniform_.data());
    if (fallback) {
      qdot_ = uniform_;
      return true;
    }
    // v = ẋ_r' + K' e, the command the method used.
    for (i64 r = 0; r < m; ++r) v_[r] = xdr_used_[r] + gain_scale_[r] * gains_[r] * error[r];
    saturated_.assign(qdot_.begin(), qdot_.end());
    std::vector<char> fixed(n, 0);
    residual_.resize(m);
    sub_.resize(n);
    for (i64 round = 0; round < n; ++round) {
      bool any_over = false;
      for (i64 i = 0; i < n; ++i) {
        if (!fixed[i] && std::abs(saturated_[i]) > qdot_max_[i]) {
          any_over = true;
          fixed[i] = 1;
          const double sign = saturated_[i] > 0 ? 1.0 : (saturated_[i] < 0 ? -1.0 : 0.0);
          saturated_[i] = sign * qdot_max_[i];
        }
      }
      if (!any_over) break;
      cols_.clear();
      for (i64 i = 0; i < n; ++i) {
        if (!fixed[i]) cols_.push_back(i);
      }
      if (cols_.empty()) break;
      for (i64 r = 0; r < m; ++r) {  // v − J_S q̇_S
        double t = 0.0;
        for (i64 i = 0; i < n; ++i) {
          if (fixed[i]) t += J[n * r + i] * saturated_[i];
        }
        residual_[r] = v_[r] - t;
      }
      if (!solve_weighted_damped(J, m, n, w, lam, residual_.data(), sub_.data())) return false;
      for (size_t c = 0; c < cols_.size(); ++c) saturated_[cols_[c]] = sub_[c];
    }
    uniform_limit(saturated_.data(), saturated_.data());
    // Keep the uniform scaling when it tracks the task better (‖J q̇ − v‖).
    if (task_residual(J, uniform_.data()) < task_residual(J, saturated_.data())) {
      saturated_ = uniform_;
    }
    // The guard: no pair within d_c may approach faster than with the uniform scaling.
    for (i64 j = 0; j < k; ++j) {
      if (!(d[j] < c_.guard_distance)) continue;
      double gs = 0.0, gu = 0.0;
      for (i64 i = 0; i < n; ++i) {
        gs += G[n * j + i] * saturated_[i];
        gu += G[n * j + i] * uniform_[i];
      }
      if (gs < std::min(0.0, gu) - 1e-12) {
        qdot_ = uniform_;
        return true;
      }
    }
    qdot_ = saturated_;
    return true;
  }

  double task_residual(const double* J, const double* qdot) const {
    const i64 n = n_, m = 3 * axes_.nt;
    double s = 0.0;
    for (i64 r = 0; r < m; ++r) {
      double t = 0.0;
      for (i64 i = 0; i < n; ++i) t += J[n * r + i] * qdot[i];
      t -= v_[r];
      s += t * t;
    }
    return std::sqrt(s);
  }

  Index order_, parent_;
  Array X_PF_, X_MC_;
  Index kind_, q_index_;
  Array axis_, local_;
  Index local_body_, prismatic_;
  Array support_;
  Index task_body_, side_body_;
  Array side_X_BG_;
  std::vector<double> q_min_, q_max_, qdot_max_, gains_;
  std::vector<i64> target_start_, target_descriptor_, target_sign_;
  PaperParameters c_{};
  double p_floor_ = 0.0, curvature_ = 0.0;
  JointTree tree_;
  AxisTables axes_;
  i64 n_ = 0;
  // Per-step work space (reused).
  std::vector<double> X_;
  PackedPairs packed_;
  ClosePairs close_;
  WorldKinematics kin_;
  std::vector<double> xdr_, xdr_used_, gain_scale_, v_, qdot_, w_jl_, col_sum_;
  std::vector<double> scale_, Jh_, N_, z_, work_n_, s_, gamma_, v_n_, target_, b_;
  std::vector<double> c_act_, h_, y_, remaining_, w_inv_sqrt_, L_, mu_;
  std::vector<double> uniform_, saturated_, residual_, sub_;
  std::vector<i64> cols_, idx_, servable_, usable_;
  std::vector<char> needs_;
  Mat J_star_, U_, JU_, A_, C_, Gu_, M_, R_inv_;
};

}  // namespace

PYBIND11_MODULE(_kernels, module) {
  module.doc() = "Compiled per-step kernels of cclik_drake.core (see core/kernels.py).";
  module.def("world_kinematics", &world_kinematics);
  module.def("build_qp", &build_qp);
  module.def("body_poses", &body_poses);
  module.def("solve_qp", &solve_qp);
  module.def("sosfilt", &sosfilt);
  module.def("parse_number_rows", &parse_number_rows);
  module.def("segment_distance", [](const Array& p0, const Array& p1, const Array& q0,
                                    const Array& q1) {
    require(p0.size() == 3 && p1.size() == 3 && q0.size() == 3 && q1.size() == 3,
            "segment_distance: 3-vectors");
    return segment_distance(p0.data(), p1.data(), q0.data(), q1.data());
  });
  module.def("segment_box_distance", [](const Array& p0, const Array& p1, const Array& half) {
    require(p0.size() == 3 && p1.size() == 3 && half.size() == 3,
            "segment_box_distance: 3-vectors");
    return segment_box_distance(p0.data(), p1.data(), half.data());
  });
  module.def("segment_ellipsoid_distance", [](const Array& p0, const Array& p1,
                                              const Array& radii) {
    require(p0.size() == 3 && p1.size() == 3 && radii.size() == 3,
            "segment_ellipsoid_distance: 3-vectors");
    return segment_ellipsoid_distance(p0.data(), p1.data(), radii.data());
  });
  module.attr("CLAMPED") = kClamped;
  module.attr("FAILED") = kFailed;
  module.attr("NON_FINITE_STEP") = kNonFiniteStep;
  module.attr("NON_FINITE_REFERENCE") = kNonFiniteReference;
  py::class_<QpControllerStep>(module, "QpControllerStep")
      .def(py::init<const Index&, const Index&, const Array&, const Array&, const Index&,
                    const Index&, const Array&, const Array&, const Index&, const Index&,
                    const Array&, const Index&, const Index&, const Array&, const Array&,
                    const Array&, const Array&, const Array&, const Array&, double, double,
                    double, double, double, double, double, double, double, double, double,
                    double, double>())
      .def("step", &QpControllerStep::step)
      .def("step_query", &QpControllerStep::step_query);
  py::class_<PairQueries>(module, "PairQueries")
      .def(py::init<const Index&, const Index&, const Array&, const Array&, const Index&,
                    const Index&, const Array&, const py::list&, const py::list&,
                    const Index&, const Array&, const Array&, const Array&, i64>())
      .def("bounds", &PairQueries::bounds)
      .def("set_exact_shapes", &PairQueries::set_exact_shapes)
      .def("exact_distances", &PairQueries::exact_distances)
      .def("distances_at", &PairQueries::distances_at)
      .def("query_at", &PairQueries::query_at)
      .def_property("closed_forms", &PairQueries::closed_forms, &PairQueries::set_closed_forms,
                    "Whether the query computes the pairs it has closed forms for itself "
                    "(default) or asks Drake for every pair.");
  py::class_<PairResultReader>(module, "PairResultReader")
      .def(py::init<const Index&, const Index&>())
      .def("distances_by_order", &PairResultReader::distances_by_order);
  py::class_<TaskPositions>(module, "TaskPositions")
      .def(py::init<const Index&, const Index&, const Array&, const Array&, const Index&,
                    const Index&, const Array&, const Index&, const Array&>())
      .def("positions_into", &TaskPositions::positions_into);
  module.def("least_distance", &least_distance_py);
  module.def("nnls", &nnls_py);
  module.attr("FALLBACK") = kFallback;
  module.attr("DEFER") = kDefer;
  py::class_<PaperControllerStep>(module, "PaperControllerStep")
      .def(py::init<const Index&, const Index&, const Array&, const Array&, const Index&,
                    const Index&, const Array&, const Array&, const Index&, const Index&,
                    const Array&, const Index&, const Index&, const Array&, const Array&,
                    const Array&, const Array&, const Array&, const Index&, const Index&,
                    const Index&, const py::dict&>())
      .def("step", &PaperControllerStep::step)
      .def("step_query", &PaperControllerStep::step_query)
      .def_static("last_deferral", [] { return std::string(defer_reason); },
                  "Why the last step deferred to the numpy update (empty if it did not).");
}
