// wbc_core: the whole-body QP of wbc.qp_tasks compiled (the "core" QP backend).
//
// One tick: Pinocchio's kinematics and dynamics at the controller's state, the QP of
// wbc.qp_osqp (same variables, cost rows, weights and constraints) assembled in place, and a
// dense dual active-set solve (Goldfarb & Idnani's method) warm in nothing but its buffers.
// Everything is allocated when the core is made; a tick allocates nothing.
//
// C ABI for ctypes (no Python headers needed). The caller binds two float64 buffers once
// (inputs, outputs; layouts in wbc/qp_core.py) and then calls wbc_core_compute and
// wbc_core_solve with the handle alone.

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/explog.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Householder>
#include <Eigen/QR>
#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <limits>
#include <new>
#include <vector>

namespace {

using Eigen::Index;
using Eigen::MatrixXd;
using Eigen::VectorXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
namespace pin = pinocchio;

constexpr double kInf = std::numeric_limits<double>::infinity();

// ---------------------------------------------------------------------------------------
// Dense strictly convex QP:  min 1/2 x'Gx + g'x  s.t.  CE x = be,  CI x >= bi
// Goldfarb & Idnani's dual method: start at the unconstrained minimum, add the most violated
// constraint, step in primal and dual space, drop a constraint whose multiplier would turn
// negative. J = L^-T Q (G = L L'), R upper triangular: the factors of the active normals.
// ---------------------------------------------------------------------------------------
class DualQP {
 public:
  void resize(Index n, Index me, Index mi) {
    n_ = n;
    me_ = me;
    mi_ = mi;
    G.setZero(n, n);
    g.setZero(n);
    CE.setZero(me, n);
    be.setZero(me);
    CI.setZero(mi, n);
    bi.setZero(mi);
    x.setZero(n);
    J_.setZero(n, n);
    R_.setZero(n, n);
    d_.setZero(n);
    z_.setZero(n);
    r_.setZero(n);
    u_.setZero(n);
    s_.setZero(mi);
    nrm_.setZero(mi);
    active_.assign(n, 0);
    in_active_.assign(mi, 0);
    llt_ = Eigen::LLT<MatrixXd>(n);
    qr_ = Eigen::HouseholderQR<MatrixXd>(n, me);
    Y_.setZero(n, me);
    c_.setZero(n);
    t_.setZero(me);
    ws_.setZero(n);
  }

  MatrixXd G;
  VectorXd g;
  RowMat CE;
  VectorXd be;
  RowMat CI;
  VectorXd bi;
  VectorXd x;
  int iterations = 0;

  // 0 solved; 1 infeasible; 2 not positive definite; 3 iteration limit; 4 dependent equalities
  //
  // The equalities are taken in one step: with G = L L' and L^-1 CE' = Q [R; 0] (Householder),
  // the equality-constrained minimum is x = -L^-T Q c, c = [-R^-T be; Q2' L^-1 g], and the
  // dual method's factors after adding them all are J = L^-T Q and R. Most ticks end there
  // (no inequality violated); J is only formed when one is.
  int solve(int max_iter, const std::vector<char>* skip = nullptr) {
    iterations = 0;
    llt_.compute(G);
    if (llt_.info() != Eigen::Success) return 2;
    Y_ = CE.transpose();
    llt_.matrixL().solveInPlace(Y_);
    qr_.compute(Y_);
    const auto& QR = qr_.matrixQR();
    double rmax = 0.0;
    for (Index i = 0; i < me_; ++i) rmax = std::max(rmax, std::abs(QR(i, i)));
    for (Index i = 0; i < me_; ++i)
      if (!(std::abs(QR(i, i)) > 1e-12 * rmax)) return 4;
    c_ = g;
    llt_.matrixL().solveInPlace(c_);
    qr_.householderQ().adjoint().applyThisOnTheLeft(c_, ws_);
    t_ = -be;
    QR.topLeftCorner(me_, me_).template triangularView<Eigen::Upper>().transpose().solveInPlace(t_);
    c_.head(me_) = t_;
    qr_.householderQ().applyThisOnTheLeft(c_, ws_);
    llt_.matrixU().solveInPlace(c_);
    x = -c_;
    // unit inequality normals (the tolerances are then distances), scaled in place
    for (Index i = 0; i < mi_; ++i) {
      double nr = CI.row(i).norm();
      nrm_[i] = nr > 0.0 ? 1.0 / nr : 0.0;
      CI.row(i) *= nrm_[i];
      bi[i] *= nrm_[i];
      in_active_[i] = 0;
    }
    bool factors = false;  // J and R formed
    q_ = me_;
    const Index q_eq = me_;
    constexpr double tol = 1e-9;
    while (true) {
      if (++iterations > max_iter) return 3;
      // most violated inequality (unit normals: s is a distance)
      Index p = -1;
      double smin = -tol;
      for (Index i = 0; i < mi_; ++i) {
        if (in_active_[i] || nrm_[i] == 0.0) continue;
        if (skip && (*skip)[i]) continue;
        double s = CI.row(i).dot(x) - bi[i];
        if (s < smin) {
          smin = s;
          p = i;
        }
      }
      if (p < 0) return 0;
      if (!factors) {
        J_.setIdentity();
        llt_.matrixU().solveInPlace(J_);  // L^-T
        qr_.householderQ().applyThisOnTheRight(J_, ws_);
        R_.setZero();
        R_.topLeftCorner(me_, me_) = QR.topLeftCorner(me_, me_).template triangularView<Eigen::Upper>();
        for (Index k = 0; k < me_; ++k) {
          active_[k] = -1 - static_cast<int>(k);
          u_[k] = 0.0;  // equalities are never dropped: their multipliers are not needed
        }
        factors = true;
      }
      double up = 0.0;  // the multiplier of p
      while (true) {
        if (++iterations > max_iter) return 3;
        direction(CI.row(p).transpose());
        // dual step length: the first active inequality whose multiplier reaches 0
        double t1 = kInf;
        Index l = -1;
        for (Index k = q_eq; k < q_; ++k) {
          if (r_[k] > 1e-14) {
            double tk = u_[k] / r_[k];
            if (tk < t1) {
              t1 = tk;
              l = k;
            }
          }
        }
        // primal step length
        double zn = z_.dot(CI.row(p).transpose());
        double t2 = kInf;
        if (zn > 1e-12) t2 = -(CI.row(p).dot(x) - bi[p]) / zn;
        if (t1 == kInf && t2 == kInf) return 1;  // no step: infeasible
        if (t2 == kInf) {                          // dual step only, drop l
          for (Index k = 0; k < q_; ++k) u_[k] -= t1 * r_[k];
          up += t1;
          drop_active(l);
          continue;
        }
        double t = std::min(t1, t2);
        x += t * z_;
        for (Index k = 0; k < q_; ++k) u_[k] -= t * r_[k];
        up += t;
        if (t2 <= t1) {  // full step: p joins the active set
          u_[q_] = up;
          if (!add_active()) return 1;
          active_[q_ - 1] = static_cast<int>(p);
          in_active_[p] = 1;
          break;
        }
        drop_active(l);  // partial step: l leaves, p is tried again
      }
    }
  }

  // multipliers of the active inequalities are not needed by the controller; the active set
  // size is (equalities + inequalities)
  Index active_size() const { return q_; }

 private:
  // d = J' np; z = J2 d2 (primal direction); r = R^-1 d1 (dual direction)
  void direction(const Eigen::Ref<const VectorXd>& np) {
    d_.noalias() = J_.transpose() * np;
    const Index n = n_;
    z_.noalias() = J_.rightCols(n - q_) * d_.tail(n - q_);
    for (Index i = q_ - 1; i >= 0; --i) {
      double s = d_[i];
      for (Index j = i + 1; j < q_; ++j) s -= R_(i, j) * r_[j];
      r_[i] = s / R_(i, i);
    }
  }

  // rotate d's tail into its entry q (Givens, applied to J's columns); R's column q = d[0..q]
  bool add_active() {
    const Index n = n_;
    for (Index j = n - 1; j > q_; --j) {
      double a = d_[j - 1], b = d_[j];
      if (b == 0.0) continue;
      double h = std::hypot(a, b);
      double c = a / h, s = b / h;
      d_[j - 1] = h;
      d_[j] = 0.0;
      for (Index k = 0; k < n; ++k) {
        double x1 = J_(k, j - 1), x2 = J_(k, j);
        J_(k, j - 1) = c * x1 + s * x2;
        J_(k, j) = -s * x1 + c * x2;
      }
    }
    if (std::abs(d_[q_]) < 1e-12) return false;  // dependent on the active normals
    for (Index i = 0; i <= q_; ++i) R_(i, q_) = d_[i];
    for (Index i = q_ + 1; i < n; ++i) R_(i, q_) = 0.0;
    ++q_;
    return true;
  }

  void drop_active(Index l) {
    const Index n = n_;
    int c = active_[l];
    if (c >= 0) in_active_[c] = 0;
    for (Index k = l; k < q_ - 1; ++k) {
      active_[k] = active_[k + 1];
      u_[k] = u_[k + 1];
      R_.col(k) = R_.col(k + 1);
    }
    --q_;
    R_.col(q_).setZero();
    // R is now upper Hessenberg from column l: Givens on rows (j, j+1)
    for (Index j = l; j < q_; ++j) {
      double a = R_(j, j), b = R_(j + 1, j);
      if (b == 0.0) continue;
      double h = std::hypot(a, b);
      double cs = a / h, sn = b / h;
      for (Index k = j; k < q_; ++k) {
        double x1 = R_(j, k), x2 = R_(j + 1, k);
        R_(j, k) = cs * x1 + sn * x2;
        R_(j + 1, k) = -sn * x1 + cs * x2;
      }
      for (Index k = 0; k < n; ++k) {
        double x1 = J_(k, j), x2 = J_(k, j + 1);
        J_(k, j) = cs * x1 + sn * x2;
        J_(k, j + 1) = -sn * x1 + cs * x2;
      }
    }
  }

  Index n_ = 0, me_ = 0, mi_ = 0, q_ = 0;
  MatrixXd J_, R_;
  VectorXd d_, z_, r_, u_, s_, nrm_;
  std::vector<int> active_;
  std::vector<char> in_active_;
  Eigen::LLT<MatrixXd> llt_;
  Eigen::HouseholderQR<MatrixXd> qr_;
  MatrixXd Y_;
  VectorXd c_, t_, ws_;
};

// ---------------------------------------------------------------------------------------
// The core: model, state, QP.
// ---------------------------------------------------------------------------------------
enum JointType {
  kFreeFlyer = 0, kRX = 1, kRY = 2, kRZ = 3, kRevoluteUnaligned = 4, kPX = 5, kPY = 6, kPZ = 7,
  kPrismaticUnaligned = 8
};

// Settings (doubles, in this order; wbc/qp_core.py writes them):
enum Param {
  P_EE_KP, P_EE_KD, P_EE_RKP, P_EE_RKD, P_EE_POS_W, P_EE_ROT_W, P_TKP, P_TKD, P_CKP, P_CKD,
  P_PKP, P_PKD, P_POSTURE_W, P_TORQUE_COST, P_FORCE_W, P_TANG_W, P_MU, P_QDD_SAFE, P_DT,
  P_REG, P_MAX_ITER, N_PARAMS
};

struct Core {
  pin::Model model;
  pin::Data data;
  bool floating = true;
  int nf = 0, nv = 0, nj = 0, nq = 0, n = 0;
  std::vector<pin::FrameIndex> feet;  // contact frames
  pin::FrameIndex tcp = 0, base = 0;
  double prm[N_PARAMS] = {};
  VectorXd rotor;                      // rotor inertia * gear^2 on M's diagonal
  VectorXd damping;                    // D qd in tau
  VectorXd lim, vmax, qmin, qmax, posture;
  VectorXd q, qd, h;
  MatrixXd M, Jf, dJf, cross;
  VectorXd zero_v;
  pin::Data::Matrix6x Jt, dJt, Jb, dJb;
  DualQP qp;
  std::vector<char> skip_box;  // the box rows, to drop them on a relaxed retry
  double* in = nullptr;
  double* out = nullptr;
  // layout offsets
  int in_T_base, in_qj, in_qd, in_T_ee, in_v_ee, in_w_ee, in_a_ee, in_com_w, in_com_t, in_wp,
      in_wr, in_ee_f, in_R_ref, in_trunk_t, in_size;
  int out_tau, out_qdd, out_f, out_com, out_vcom, out_T_tcp, out_T_base_frame, out_info,
      out_feet, out_size;
  bool com_ready = false;
};

void set_mat4(double* dst, const pin::SE3& T) {
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) dst[4 * i + j] = T.rotation()(i, j);
    dst[4 * i + 3] = T.translation()[i];
  }
  dst[12] = dst[13] = dst[14] = 0.0;
  dst[15] = 1.0;
}

Eigen::Matrix3d mat3(const double* p, int stride = 4) {
  Eigen::Matrix3d R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = p[stride * i + j];
  return R;
}

// Joints 1..njoints-1 of a Pinocchio model from their description (wbc_core_new's layout).
bool build_joints(pin::Model& m, int njoints, const int* types, const int* parents,
                  const double* placements, const double* axes, const double* inertias) {
  for (int i = 1; i < njoints; ++i) {
    const double* P = placements + 12 * (i - 1);
    pin::SE3 T(mat3(P, 3), Eigen::Vector3d(P[9], P[10], P[11]));
    const double* a = axes + 3 * (i - 1);
    const Eigen::Vector3d ax(a[0], a[1], a[2]);
    const int par = parents[i - 1];
    const std::string name = "j" + std::to_string(i);
    pin::JointIndex jid;
    switch (types[i - 1]) {
      case kFreeFlyer: jid = m.addJoint(par, pin::JointModelFreeFlyer(), T, name); break;
      case kRX: jid = m.addJoint(par, pin::JointModelRX(), T, name); break;
      case kRY: jid = m.addJoint(par, pin::JointModelRY(), T, name); break;
      case kRZ: jid = m.addJoint(par, pin::JointModelRZ(), T, name); break;
      case kRevoluteUnaligned:
        jid = m.addJoint(par, pin::JointModelRevoluteUnaligned(ax), T, name);
        break;
      case kPX: jid = m.addJoint(par, pin::JointModelPX(), T, name); break;
      case kPY: jid = m.addJoint(par, pin::JointModelPY(), T, name); break;
      case kPZ: jid = m.addJoint(par, pin::JointModelPZ(), T, name); break;
      case kPrismaticUnaligned:
        jid = m.addJoint(par, pin::JointModelPrismaticUnaligned(ax), T, name);
        break;
      default: return false;
    }
    const double* I = inertias + 10 * (i - 1);
    Eigen::Matrix3d Ic;
    Ic << I[4], I[5], I[7], I[5], I[6], I[8], I[7], I[8], I[9];
    m.appendBodyToJoint(jid, pin::Inertia(I[0], Eigen::Vector3d(I[1], I[2], I[3]), Ic),
                        pin::SE3::Identity());
  }
  return true;
}

bool add_frames(pin::Model& m, int nframes, const int* frame_parents,
                const double* frame_placements, std::vector<pin::FrameIndex>& out) {
  for (int k = 0; k < nframes; ++k) {
    const double* P = frame_placements + 12 * k;
    pin::SE3 T(mat3(P, 3), Eigen::Vector3d(P[9], P[10], P[11]));
    out.push_back(m.addFrame(
        pin::Frame("f" + std::to_string(k), frame_parents[k], T, pin::OP_FRAME)));
  }
  return true;
}

// ---------------------------------------------------------------------------------------
// The state estimator's tick (wbc.estimator.StateEstimator.update, the common path): IMU
// orientation, leg kinematics, the complementary filter, the position integration and the
// history push. Python keeps the checks, the clock, the pose corrections and the rare paths;
// the state lives in float64 arrays both sides write (bound once).
// ---------------------------------------------------------------------------------------
struct Est {
  pin::Model model;
  pin::Data data;
  std::vector<pin::FrameIndex> feet;
  std::vector<int> idx_q, idx_v;
  Eigen::VectorXd q, v;
  bool floating = true, imu_is_base = true;
  int nj = 0, nh = 0, head = 0;
  double R_bi[9] = {}, r_imu[3] = {}, contact_h = 0.0, tau = 0.0, g_z = 0.0, spread_s = 0.0;
  double* in = nullptr;   // [t, dt, first, q (nj), dq (nj), quat wxyz (4), gyro (3), accel (3)]
  double* st = nullptr;   // [p 3, pending 3, v_imu 3, cy, sy, yaw, spreading, R0 (9)]
  double* out = nullptr;  // [ob rows 9, b 3, w_b 3, rows_wb 9, spare 3, contacts (nfeet)]
  double* h_t = nullptr;  // the history's arrays (n), (n, 3), (n, 3, 3)
  double* h_p = nullptr;
  double* h_R = nullptr;
};

}  // namespace

#define WBC_API __attribute__((visibility("default")))

extern "C" {

// Make a core. Joints 1..njoints-1 (joint 0 is the universe): type, parent, placement
// (R row-major 9, p 3), axis (3), inertia (mass, lever 3, I xx xy yy xz yz zz); frames:
// parent joint and placement (12) each, in the order feet..., tcp, base. rotor: (nv,) added
// to M's diagonal; damping (nv,). Returns null on bad input.
WBC_API void* wbc_core_new(int njoints, const int* types, const int* parents, const double* placements,
                   const double* axes, const double* inertias, int nframes,
                   const int* frame_parents, const double* frame_placements, int n_feet,
                   int floating, const double* rotor, const double* damping) {
  Core* c = new (std::nothrow) Core();
  if (!c) return nullptr;
  try {
    pin::Model& m = c->model;
    if (nframes != n_feet + 2 ||
        !build_joints(m, njoints, types, parents, placements, axes, inertias)) {
      delete c;
      return nullptr;
    }
    std::vector<pin::FrameIndex> fids;
    add_frames(m, nframes, frame_parents, frame_placements, fids);
    for (int k = 0; k < n_feet; ++k) c->feet.push_back(fids[k]);
    c->tcp = fids[n_feet];
    c->base = fids[n_feet + 1];
    c->data = pin::Data(m);
    c->floating = floating != 0;
    c->nf = c->floating ? n_feet : 0;
    c->nv = m.nv;
    c->nq = m.nq;
    c->nj = m.nv - 6;
    c->n = c->nv + 3 * c->nf;
    c->rotor = Eigen::Map<const VectorXd>(rotor, m.nv);
    c->damping = Eigen::Map<const VectorXd>(damping, m.nv);
    c->q = pin::neutral(m);
    c->qd.setZero(m.nv);
    c->h.setZero(m.nv);
    c->M.setZero(m.nv, m.nv);
    c->Jf.setZero(3 * c->nf, m.nv);
    c->cross.setZero(m.nv, 3 * c->nf);
    c->zero_v.setZero(m.nv);
    c->dJf.setZero(3 * c->nf, m.nv);
    c->Jt.setZero(6, m.nv);
    c->dJt.setZero(6, m.nv);
    c->Jb.setZero(6, m.nv);
    c->dJb.setZero(6, m.nv);
    const int nj = c->nj, nf = c->nf, nv = c->nv;
    c->lim.setZero(nj);
    c->vmax.setZero(nj);
    c->qmin.setZero(nj);
    c->qmax.setZero(nj);
    c->posture.setZero(nj);
    // equalities: the base's 6 rows, then the stance feet; inequalities: torques (2 nj),
    // qdd box (2 nj), friction (5 per foot)
    c->qp.resize(c->n, 6 + 3 * nf, 4 * nj + 5 * nf);
    c->skip_box.assign(4 * nj + 5 * nf, 0);
    int o = 0;
    c->in_T_base = o; o += 16;
    c->in_qj = o; o += nj;
    c->in_qd = o; o += nv;
    c->in_T_ee = o; o += 16;
    c->in_v_ee = o; o += 3;
    c->in_w_ee = o; o += 3;
    c->in_a_ee = o; o += 3;
    c->in_com_w = o; o += 1;
    c->in_com_t = o; o += 3;
    c->in_wp = o; o += 1;
    c->in_wr = o; o += 1;
    c->in_ee_f = o; o += 1;
    c->in_R_ref = o; o += 9;
    c->in_trunk_t = o; o += 3;
    c->in_size = o;
    o = 0;
    c->out_tau = o; o += nj;
    c->out_qdd = o; o += nv;
    c->out_f = o; o += 3 * nf;
    c->out_com = o; o += 3;
    c->out_vcom = o; o += 3;
    c->out_T_tcp = o; o += 16;
    c->out_T_base_frame = o; o += 16;
    c->out_info = o; o += 6;  // status, iterations, relaxed, active set size, assembly [s], solve [s]
    c->out_feet = o; o += 3 * c->nf;  // the contact frames' positions in odom
    c->out_size = o;
  } catch (...) {
    delete c;
    return nullptr;
  }
  return c;
}

WBC_API void wbc_core_free(void* h) { delete static_cast<Core*>(h); }

// sizes: [nv, nj, nf, n, n_eq, n_in, in_size, out_size]
WBC_API void wbc_core_sizes(void* h, int* s) {
  Core* c = static_cast<Core*>(h);
  s[0] = c->nv; s[1] = c->nj; s[2] = c->nf; s[3] = c->n;
  s[4] = 6 + 3 * c->nf; s[5] = 4 * c->nj + 5 * c->nf; s[6] = c->in_size; s[7] = c->out_size;
}

// params: N_PARAMS doubles; then (nj,) torque limits, velocity limits, qmin, qmax, posture
WBC_API void wbc_core_configure(void* h, const double* params, const double* lim, const double* vmax,
                        const double* qmin, const double* qmax, const double* posture) {
  Core* c = static_cast<Core*>(h);
  for (int i = 0; i < N_PARAMS; ++i) c->prm[i] = params[i];
  const int nj = c->nj;
  c->lim = Eigen::Map<const VectorXd>(lim, nj);
  c->vmax = Eigen::Map<const VectorXd>(vmax, nj);
  c->qmin = Eigen::Map<const VectorXd>(qmin, nj);
  c->qmax = Eigen::Map<const VectorXd>(qmax, nj);
  c->posture = Eigen::Map<const VectorXd>(posture, nj);
}

WBC_API void wbc_core_bind(void* h, double* in, double* out) {
  Core* c = static_cast<Core*>(h);
  c->in = in;
  c->out = out;
}

// The state (T_base, qj, qd of the input buffer) -> kinematics, dynamics, the CoM and its
// velocity, the tcp and base frames (output buffer).
WBC_API void wbc_core_compute(void* h) {
  Core* c = static_cast<Core*>(h);
  const double* in = c->in;
  double* out = c->out;
  const pin::Model& m = c->model;
  pin::Data& d = c->data;
  Eigen::Matrix3d Rb = mat3(in + c->in_T_base);
  Eigen::Quaterniond qb(Rb);
  qb.normalize();
  c->q[0] = in[c->in_T_base + 3];
  c->q[1] = in[c->in_T_base + 7];
  c->q[2] = in[c->in_T_base + 11];
  c->q[3] = qb.x(); c->q[4] = qb.y(); c->q[5] = qb.z(); c->q[6] = qb.w();
  for (int i = 0; i < c->nj; ++i) c->q[7 + i] = in[c->in_qj + i];
  for (int i = 0; i < c->nv; ++i) c->qd[i] = in[c->in_qd + i];
  pin::computeJointJacobiansTimeVariation(m, d, c->q, c->qd);  // kinematics, J, dJ
  pin::updateFramePlacements(m, d);
  pin::crba(m, d, c->q, pin::Convention::WORLD);
  c->M = d.M.selfadjointView<Eigen::Upper>();
  c->M.diagonal() += c->rotor;
  c->h = pin::nonLinearEffects(m, d, c->q, c->qd);
  c->h += c->damping.cwiseProduct(c->qd);
  pin::centerOfMass(m, d, c->q, c->qd, false);
  for (int i = 0; i < 3; ++i) {
    out[c->out_com + i] = d.com[0][i];
    out[c->out_vcom + i] = d.vcom[0][i];
  }
  set_mat4(out + c->out_T_tcp, d.oMf[c->tcp]);
  set_mat4(out + c->out_T_base_frame, d.oMf[c->base]);
  for (int k = 0; k < c->nf; ++k)
    for (int i = 0; i < 3; ++i) out[c->out_feet + 3 * k + i] = d.oMf[c->feet[k]].translation()[i];
  c->com_ready = true;
}

// The QP at the computed state with the input buffer's targets and weights; the output
// buffer gets tau (nj), qdd (nv), f (3 nf) and info [status, iterations, relaxed, active].
// status: 0 solved, 1 infeasible, 2 not positive definite, 3 iteration limit, 4 dependent
// equalities, 5 no state computed.
WBC_API int wbc_core_solve(void* h) {
  Core* c = static_cast<Core*>(h);
  double* out = c->out;
  if (!c->com_ready) {
    out[c->out_info] = 5;
    return 5;
  }
  const auto clk0 = std::chrono::steady_clock::now();
  const double* in = c->in;
  const double* P = c->prm;
  const pin::Model& m = c->model;
  pin::Data& d = c->data;
  const int nv = c->nv, nj = c->nj, nf = c->nf, n = c->n;
  const auto LWA = pin::LOCAL_WORLD_ALIGNED;
  DualQP& qp = c->qp;
  const VectorXd& qd = c->qd;
  MatrixXd& G = qp.G;
  VectorXd& g = qp.g;
  G.setZero();
  g.setZero();

  // -- contact Jacobians
  for (int i = 0; i < nf; ++i) {
    c->Jt.setZero();
    c->dJt.setZero();
    pin::getFrameJacobian(m, d, c->feet[i], LWA, c->Jt);
    pin::getFrameJacobianTimeVariation(m, d, c->feet[i], LWA, c->dJt);
    c->Jf.middleRows(3 * i, 3) = c->Jt.topRows(3);
    c->dJf.middleRows(3 * i, 3) = c->dJt.topRows(3);
  }

  // -- equalities: the base rows and the stance feet
  RowMat& CE = qp.CE;
  VectorXd& be = qp.be;
  CE.setZero();
  if (c->floating) {
    CE.block(0, 0, 6, nv) = c->M.topRows(6);
    if (nf) CE.block(0, nv, 6, 3 * nf) = -c->Jf.leftCols(6).transpose();
    be.head(6) = -c->h.head(6);
    CE.block(6, 0, 3 * nf, nv) = c->Jf;
    be.segment(6, 3 * nf) = -(c->dJf * qd);
  } else {
    CE.block(0, 0, 6, 6).setIdentity();
    be.head(6).setZero();
  }

  // -- inequalities
  RowMat& CI = qp.CI;
  VectorXd& bi = qp.bi;
  CI.setZero();
  // torque rows tau_j = M_j qdd + h_j - Jf_j' f, -lim <= tau_j <= lim
  for (int j = 0; j < nj; ++j) {
    CI.block(j, 0, 1, nv) = c->M.row(6 + j);
    if (nf) CI.block(j, nv, 1, 3 * nf) = -c->Jf.col(6 + j).transpose();
    CI.row(nj + j) = -CI.row(j);
    bi[j] = -c->lim[j] - c->h[6 + j];
    bi[nj + j] = -c->lim[j] + c->h[6 + j];
  }
  // qdd bounds of the velocity and joint limits (wbc.qp_osqp's, PlaCo's merged per joint)
  const double idt = 1.0 / P[P_DT], safe = P[P_QDD_SAFE];
  bool infeasible_box = false;
  for (int j = 0; j < nj; ++j) {
    double qj = c->q[7 + j], vj = qd[6 + j], vm = c->vmax[j];
    double ub = std::min(vm, std::sqrt(2.0 * safe * std::max(c->qmax[j] - qj, 0.0)));
    double lb = std::min(vm, std::sqrt(2.0 * safe * std::max(qj - c->qmin[j], 0.0)));
    ub = (ub - vj) * idt;
    lb = (-lb - vj) * idt;
    if (qj > c->qmax[j]) ub = std::min((vm - vj) * idt, -safe);
    if (qj < c->qmin[j]) lb = std::max((-vm - vj) * idt, safe);
    if (lb > ub) infeasible_box = true;
    int r = 2 * nj + j;
    CI(r, 6 + j) = 1.0;  // qdd_j >= lb
    bi[r] = lb;
    CI(r + nj, 6 + j) = -1.0;  // -qdd_j >= -ub
    bi[r + nj] = -ub;
  }
  const double mu = P[P_MU];
  for (int i = 0; i < nf; ++i) {
    int r = 4 * nj + 5 * i, cc = nv + 3 * i;
    CI(r, cc + 2) = 1.0;  // fz >= 0
    bi[r] = 0.0;
    CI(r + 1, cc) = -1.0; CI(r + 1, cc + 2) = mu;  // mu fz - fx >= 0
    CI(r + 2, cc) = 1.0; CI(r + 2, cc + 2) = mu;   // fx + mu fz >= 0
    CI(r + 3, cc + 1) = -1.0; CI(r + 3, cc + 2) = mu;
    CI(r + 4, cc + 1) = 1.0; CI(r + 4, cc + 2) = mu;
    bi.segment(r + 1, 4).setZero();
  }

  // -- cost: sum of w/2 |A x - b|^2, as G += w A'A, g -= w A'b
  auto add_rows = [&](const Eigen::Ref<const MatrixXd>& A, const Eigen::Ref<const VectorXd>& b,
                      double w) {
    G.topLeftCorner(nv, nv).noalias() += w * A.transpose() * A;
    g.head(nv).noalias() -= w * A.transpose() * b;
  };
  // EE
  c->Jt.setZero();
  c->dJt.setZero();
  pin::getFrameJacobian(m, d, c->tcp, LWA, c->Jt);
  pin::getFrameJacobianTimeVariation(m, d, c->tcp, LWA, c->dJt);
  const pin::SE3& Tt = d.oMf[c->tcp];
  Eigen::Matrix<double, 6, 1> Jv = c->Jt * qd, dJv = c->dJt * qd;
  const double* Te = in + c->in_T_ee;
  const double ee_f = in[c->in_ee_f];
  {
    Eigen::Vector3d pe(Te[3], Te[7], Te[11]);
    Eigen::Vector3d v(in + c->in_v_ee), w(in + c->in_w_ee), a(in + c->in_a_ee);
    Eigen::Vector3d bp = P[P_EE_KP] * (pe - Tt.translation()) + P[P_EE_KD] * (v - Jv.head(3)) +
                         a - dJv.head(3);
    Eigen::Matrix3d Rerr = mat3(Te) * Tt.rotation().transpose();
    Eigen::Vector3d br = P[P_EE_RKP] * pin::log3(Rerr) + P[P_EE_RKD] * (w - Jv.tail(3)) -
                         dJv.tail(3);
    add_rows(c->Jt.topRows(3), bp, P[P_EE_POS_W] * ee_f);
    add_rows(c->Jt.bottomRows(3), br, P[P_EE_ROT_W] * ee_f);
  }
  if (c->floating) {
    c->Jb.setZero();
    c->dJb.setZero();
    pin::getFrameJacobian(m, d, c->base, LWA, c->Jb);
    pin::getFrameJacobianTimeVariation(m, d, c->base, LWA, c->dJb);
    const pin::SE3& Tb = d.oMf[c->base];
    Eigen::Matrix<double, 6, 1> bv = c->Jb * qd, dbv = c->dJb * qd;
    const double tkp = P[P_TKP], tkd = P[P_TKD];
    Eigen::Matrix3d Rref = mat3(in + c->in_R_ref, 3);
    Eigen::Vector3d ptr(in + c->in_trunk_t);
    Eigen::Vector3d br = tkp * pin::log3(Rref * Tb.rotation().transpose()) - tkd * bv.tail(3) -
                         dbv.tail(3);
    Eigen::Vector3d bp = tkp * (ptr - Tb.translation()) - tkd * bv.head(3) - dbv.head(3);
    add_rows(c->Jb.bottomRows(3), br, in[c->in_wr]);
    add_rows(c->Jb.topRows(3), bp, in[c->in_wp]);
    const double com_w = in[c->in_com_w];
    if (com_w > 0.0) {
      // CoM xy: J_com and its drift dJ_com qd (the CoM acceleration at qdd = 0)
      const pin::Data::Matrix3x& Jc = pin::jacobianCenterOfMass(m, d, c->q, false);
      pin::centerOfMass(m, d, c->q, qd, c->zero_v, false);
      Eigen::Vector2d bc;
      for (int i = 0; i < 2; ++i)
        bc[i] = P[P_CKP] * (in[c->in_com_t + i] - d.com[0][i]) -
                P[P_CKD] * d.vcom[0][i] - d.acom[0][i];
      add_rows(Jc.topRows(2), bc, com_w);
    }
  }
  // torques over the joints: tau_j = [M_j, -Jf_j'] x + h_j, weight torque_cost
  {
    const double wt = P[P_TORQUE_COST];
    MatrixXd& A = c->M;  // rows 6.. of the torque map
    auto Mj = A.bottomRows(nj);
    G.topLeftCorner(nv, nv).noalias() += wt * Mj.transpose() * Mj;
    g.head(nv).noalias() += wt * Mj.transpose() * c->h.tail(nj);
    if (nf) {
      auto Jj = c->Jf.rightCols(nj);  // (3nf, nj): Jf_j' = Jj'
      MatrixXd& cross = c->cross;  // (nv, 3nf)
      cross.noalias() = -wt * (Mj.transpose() * Jj.transpose());
      G.topRightCorner(nv, 3 * nf) += cross;
      G.bottomLeftCorner(3 * nf, nv) += cross.transpose();
      G.bottomRightCorner(3 * nf, 3 * nf).noalias() += wt * Jj * Jj.transpose();
      g.tail(3 * nf).noalias() -= wt * Jj * c->h.tail(nj);
    }
  }
  // posture, forces, regularisation
  const double wpost = P[P_POSTURE_W];
  for (int j = 0; j < nj; ++j) {
    double b = P[P_PKP] * (c->posture[j] - c->q[7 + j]) - P[P_PKD] * qd[6 + j];
    G(6 + j, 6 + j) += wpost;
    g[6 + j] -= wpost * b;
  }
  for (int i = 0; i < nf; ++i) {
    int cc = nv + 3 * i;
    for (int k = 0; k < 3; ++k) G(cc + k, cc + k) += P[P_FORCE_W];
    G(cc, cc) += P[P_TANG_W];
    G(cc + 1, cc + 1) += P[P_TANG_W];
  }
  G.diagonal().array() += P[P_REG];

  // -- solve; on failure (or box infeasible alone) again without the qdd box
  const auto clk1 = std::chrono::steady_clock::now();
  const int max_iter = static_cast<int>(P[P_MAX_ITER]);
  int relaxed = 0;
  int st;
  if (infeasible_box) {
    for (int r = 2 * nj; r < 4 * nj; ++r) c->skip_box[r] = 1;
    relaxed = 1;
    st = qp.solve(max_iter, &c->skip_box);
  } else {
    st = qp.solve(max_iter);
    if (st != 0) {
      for (int r = 2 * nj; r < 4 * nj; ++r) c->skip_box[r] = 1;
      relaxed = 1;
      st = qp.solve(max_iter, &c->skip_box);
    }
  }
  if (relaxed)
    for (int r = 2 * nj; r < 4 * nj; ++r) c->skip_box[r] = 0;
  const VectorXd& x = qp.x;
  out[c->out_info] = st;
  out[c->out_info + 1] = qp.iterations;
  out[c->out_info + 2] = relaxed;
  out[c->out_info + 3] = static_cast<double>(qp.active_size());
  out[c->out_info + 4] = std::chrono::duration<double>(clk1 - clk0).count();
  out[c->out_info + 5] = std::chrono::duration<double>(std::chrono::steady_clock::now() - clk1).count();
  if (st != 0 || !x.allFinite()) return st != 0 ? st : 1;
  // tau = M_j qdd + h_j - Jf_j' f
  Eigen::Map<VectorXd> tau(out + c->out_tau, nj);
  tau.noalias() = c->M.bottomRows(nj) * x.head(nv) + c->h.tail(nj);
  if (nf) tau.noalias() -= c->Jf.rightCols(nj).transpose() * x.tail(3 * nf);
  for (int i = 0; i < nv; ++i) out[c->out_qdd + i] = x[i];
  for (int i = 0; i < 3 * nf; ++i) out[c->out_f + i] = x[nv + i];
  return 0;
}

// The last computed mass matrix (nv x nv, row-major), h (nv), contact Jacobians (3nf x nv,
// row-major): for the tests against PlaCo.
WBC_API void wbc_core_dynamics(void* h, double* M, double* hh, double* Jf) {
  Core* c = static_cast<Core*>(h);
  Eigen::Map<RowMat>(M, c->nv, c->nv) = c->M;
  Eigen::Map<VectorXd>(hh, c->nv) = c->h;
  if (c->nf) {
    const pin::Model& m = c->model;
    for (int i = 0; i < c->nf; ++i) {
      c->Jt.setZero();
      pin::getFrameJacobian(m, c->data, c->feet[i], pin::LOCAL_WORLD_ALIGNED, c->Jt);
      c->Jf.middleRows(3 * i, 3) = c->Jt.topRows(3);
    }
    Eigen::Map<RowMat>(Jf, 3 * c->nf, c->nv) = c->Jf;
  }
}

}  // extern "C"

// ---------------------------------------------------------------------------------------
// The estimator's tick (see struct Est).
// ---------------------------------------------------------------------------------------
extern "C" {

// A model of the robot's frames (RobotFrames': fingers included) and its feet; idx_q / idx_v:
// (nj,) the spec joints' q and v indices; params: [contact_height, tau, gravity, spread_s,
// imu_is_base, floating]; R_bi (9, row-major), r_imu (3); nh: the history's length.
WBC_API void* wbc_est_new(int njoints, const int* types, const int* parents,
                          const double* placements, const double* axes, const double* inertias,
                          int n_feet, const int* frame_parents, const double* frame_placements,
                          int nj, const int* idx_q, const int* idx_v, const double* params,
                          const double* R_bi, const double* r_imu, int nh) {
  Est* e = new (std::nothrow) Est();
  if (!e) return nullptr;
  try {
    if (!build_joints(e->model, njoints, types, parents, placements, axes, inertias)) {
      delete e;
      return nullptr;
    }
    add_frames(e->model, n_feet, frame_parents, frame_placements, e->feet);
    e->data = pin::Data(e->model);
    e->nj = nj;
    e->idx_q.assign(idx_q, idx_q + nj);
    e->idx_v.assign(idx_v, idx_v + nj);
    e->q = pin::neutral(e->model);
    e->v.setZero(e->model.nv);
    e->contact_h = params[0];
    e->tau = params[1];
    e->g_z = -params[2];
    e->spread_s = params[3];
    e->imu_is_base = params[4] != 0.0;
    e->floating = params[5] != 0.0;
    for (int i = 0; i < 9; ++i) e->R_bi[i] = R_bi[i];
    for (int i = 0; i < 3; ++i) e->r_imu[i] = r_imu[i];
    e->nh = nh;
  } catch (...) {
    delete e;
    return nullptr;
  }
  return e;
}

WBC_API void wbc_est_free(void* h) { delete static_cast<Est*>(h); }

WBC_API void wbc_est_bind(void* h, double* in, double* st, double* out, double* h_t, double* h_p,
                          double* h_R) {
  Est* e = static_cast<Est*>(h);
  e->in = in;
  e->st = st;
  e->out = out;
  e->h_t = h_t;
  e->h_p = h_p;
  e->h_R = h_R;
}

WBC_API void wbc_est_clear(void* h) { static_cast<Est*>(h)->head = 0; }

// One tick: returns 0; 2: the IMU quaternion is zero or not finite; 3: q, dq, gyro or accel
// is not finite (nothing changed on an error).
WBC_API int wbc_est_tick(void* h) {
  Est* e = static_cast<Est*>(h);
  const double* in = e->in;
  double* st = e->st;
  double* out = e->out;
  const int nj = e->nj, nf = static_cast<int>(e->feet.size());
  const double t = in[0], dt_in = in[1];
  const bool first = in[2] != 0.0;
  const double* qj = in + 3;
  const double* dqj = qj + nj;
  const double* quat = dqj + nj;
  const double* gyro = quat + 4;
  const double* accel = gyro + 3;
  // a dot product is NaN / inf as soon as one entry is (the Python estimator's check)
  double dots, gg = 0.0, aa = 0.0, qq = 0.0, vv = 0.0;
  for (int i = 0; i < 3; ++i) {
    gg += gyro[i] * gyro[i];
    aa += accel[i] * accel[i];
  }
  for (int i = 0; i < nj; ++i) {
    qq += qj[i] * qj[i];
    vv += dqj[i] * dqj[i];
  }
  dots = gg + aa + qq + vv;
  if (!std::isfinite(dots)) return 3;
  // wbc.se3.quat_to_rows
  double w = quat[0], x = quat[1], y = quat[2], z = quat[3];
  const double nq = std::sqrt(w * w + x * x + y * y + z * z);
  if (!(nq > 0.0 && std::isfinite(nq))) return 2;
  w /= nq; x /= nq; y /= nq; z /= nq;
  const double wi[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)};
  double wb[9];  // R_world_base = R_wi (R_ib = R_bi')
  if (e->imu_is_base) {
    for (int i = 0; i < 9; ++i) wb[i] = wi[i];
  } else {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        wb[3 * i + j] = wi[3 * i] * e->R_bi[3 * j] + wi[3 * i + 1] * e->R_bi[3 * j + 1] +
                        wi[3 * i + 2] * e->R_bi[3 * j + 2];
  }
  double& cy = st[9];
  double& sy = st[10];
  if (first) {  // yaw offset from the reset pose: m = R0 R_wb'
    const double* R0 = st + 13;
    double m[9];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        m[3 * i + j] = R0[3 * i] * wb[3 * j] + R0[3 * i + 1] * wb[3 * j + 1] +
                       R0[3 * i + 2] * wb[3 * j + 2];
    double yaw = std::atan2(m[3] - m[1], m[0] + m[4]);
    // Python's (a + pi) % (2 pi) - pi
    const double two_pi = 2.0 * M_PI;
    double r = std::fmod(yaw + M_PI, two_pi);
    if (r != 0.0 && r < 0.0) r += two_pi;
    yaw = r - M_PI;
    st[11] = yaw;
    cy = std::cos(yaw);
    sy = std::sin(yaw);
  }
  auto yawed = [&](const double* r, double* o) {
    for (int j = 0; j < 3; ++j) {
      o[j] = cy * r[j] - sy * r[3 + j];
      o[3 + j] = sy * r[j] + cy * r[3 + j];
      o[6 + j] = r[6 + j];
    }
  };
  double ob[9];
  yawed(wb, ob);
  double wx, wy, wz;
  if (e->imu_is_base) {
    wx = gyro[0]; wy = gyro[1]; wz = gyro[2];
  } else {
    const double* R = e->R_bi;
    wx = R[0] * gyro[0] + R[1] * gyro[1] + R[2] * gyro[2];
    wy = R[3] * gyro[0] + R[4] * gyro[1] + R[5] * gyro[2];
    wz = R[6] * gyro[0] + R[7] * gyro[1] + R[8] * gyro[2];
  }
  // legs: feet relative to the base origin, base frame (RobotFrames.feet_kinematics_base)
  for (int k = 0; k < nj; ++k) {
    e->q[e->idx_q[k]] = qj[k];
    e->v[e->idx_v[k]] = dqj[k];
  }
  if (e->floating) {
    e->v[3] = wx; e->v[4] = wy; e->v[5] = wz;
  }
  pin::forwardKinematics(e->model, e->data, e->q, e->v);
  const double gx = ob[6], gy = ob[7], gz = ob[8];
  double hmin = std::numeric_limits<double>::infinity();
  double hs[16], pv[16][3];
  for (int i = 0; i < nf; ++i) {
    const pin::SE3& M = pin::updateFramePlacement(e->model, e->data, e->feet[i]);
    const Eigen::Vector3d lin =
        pin::getFrameVelocity(e->model, e->data, e->feet[i], pin::LOCAL_WORLD_ALIGNED).linear();
    const Eigen::Vector3d& p = M.translation();
    hs[i] = p[0] * gx + p[1] * gy + p[2] * gz;
    hmin = std::min(hmin, hs[i]);
    pv[i][0] = lin[0]; pv[i][1] = lin[1]; pv[i][2] = lin[2];
  }
  const double thr = hmin + e->contact_h;
  double sx = 0.0, sy_ = 0.0, sz = 0.0;
  int n_c = 0;
  for (int i = 0; i < nf; ++i) {
    const bool c = hs[i] < thr;
    out[27 + i] = c ? 1.0 : 0.0;
    if (c) {
      sx = sx + pv[i][0]; sy_ = sy_ + pv[i][1]; sz = sz + pv[i][2];
      ++n_c;
    }
  }
  const double k = -1.0 / n_c;
  const double rx = e->r_imu[0], ry = e->r_imu[1], rz = e->r_imu[2];
  const double lx = wy * rz - wz * ry, ly = wz * rx - wx * rz, lz = wx * ry - wy * rx;
  auto mv = [](const double* r, double a, double b, double c, double* o) {
    o[0] = r[0] * a + r[1] * b + r[2] * c;
    o[1] = r[3] * a + r[4] * b + r[5] * c;
    o[2] = r[6] * a + r[7] * b + r[8] * c;
  };
  double u[3];
  mv(ob, sx * k + lx, sy_ * k + ly, sz * k + lz, u);
  double* vimu = st + 6;
  double vx, vy, vz, dt;
  if (first) {
    dt = 0.0;
    vx = u[0]; vy = u[1]; vz = u[2];
  } else {
    dt = dt_in;
    double a[3];
    if (e->imu_is_base) {
      mv(ob, accel[0], accel[1], accel[2], a);
    } else {
      double owi[9];
      yawed(wi, owi);
      mv(owi, accel[0], accel[1], accel[2], a);
    }
    const double qx = vimu[0] + a[0] * dt, qy = vimu[1] + a[1] * dt,
                 qz = vimu[2] + (a[2] + e->g_z) * dt;
    const double alpha = dt / (e->tau + dt);
    vx = qx + alpha * (u[0] - qx);
    vy = qy + alpha * (u[1] - qy);
    vz = qz + alpha * (u[2] - qz);
  }
  vimu[0] = vx; vimu[1] = vy; vimu[2] = vz;
  double m3[3];
  mv(ob, lx, ly, lz, m3);
  const double bx = vx - m3[0], by = vy - m3[1], bz = vz - m3[2];
  double* p = st;
  double p0x = p[0], p0y = p[1], p0z = p[2];
  double* pending = st + 3;
  if (st[12] != 0.0) {  // spreading: a share of the pending correction glides in
    const double f = dt > 0.0 ? std::min(1.0, dt / e->spread_s) : 0.0;
    const double cx = pending[0] * f, cyy = pending[1] * f, cz = pending[2] * f;
    pending[0] -= cx; pending[1] -= cyy; pending[2] -= cz;
    for (int i = 0; i < e->nh; ++i) {
      e->h_p[3 * i] += cx; e->h_p[3 * i + 1] += cyy; e->h_p[3 * i + 2] += cz;
    }
    p0x = p0x + cx; p0y = p0y + cyy; p0z = p0z + cz;
    const double mx = std::max(std::abs(pending[0]), std::max(std::abs(pending[1]), std::abs(pending[2])));
    st[12] = mx > 1e-9 ? 1.0 : 0.0;
  }
  p[0] = p0x + bx * dt; p[1] = p0y + by * dt; p[2] = p0z + bz * dt;
  // history push (t, p, R_wb)
  const int i = e->head;
  e->h_t[i] = t;
  for (int j = 0; j < 3; ++j) e->h_p[3 * i + j] = p[j];
  for (int j = 0; j < 9; ++j) e->h_R[9 * i + j] = wb[j];
  e->head = (i + 1) % e->nh;
  for (int j = 0; j < 9; ++j) out[j] = ob[j];
  out[9] = bx; out[10] = by; out[11] = bz;
  out[12] = wx; out[13] = wy; out[14] = wz;
  for (int j = 0; j < 9; ++j) out[15 + j] = wb[j];
  // out[24..26] spare; then the contacts; then T_odom_base (16) and v_base = R' b (3)
  double* T = out + 27 + nf;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) T[4 * r + c] = ob[3 * r + c];
    T[4 * r + 3] = p[r];
  }
  T[12] = T[13] = T[14] = 0.0;
  T[15] = 1.0;
  double* vb = T + 16;
  for (int c = 0; c < 3; ++c) vb[c] = ob[c] * bx + ob[3 + c] * by + ob[6 + c] * bz;
  return 0;
}

}  // extern "C"
