// wbc_tick: the rest of the controller's tick compiled beside the QP core (same library).
//
//  - the trajectory buffer's sample (wbc.trajectory.TrajectoryBuffer.sample): the merged
//    pieces evaluated and blended, the speed limit, the acceleration / jerk shaping and the
//    reach clamp of the controller. Python keeps the chunks' checks and the layer bookkeeping
//    (add, hold, clear) and hands the fitted pieces over when they change;
//  - the slip monitor (wbc.slip.SlipMonitor.update): displacement from the latch, foot speed
//    over a window, contact loss, hysteresis, settle and re-latch, the EE yield request.
//
// Both follow their Python counterparts operation for operation (the same IEEE arithmetic in
// the same order; the tests compare them). C ABI for ctypes; one bound float64 output buffer
// each; a tick allocates nothing (the slip history grows only if a window holds more
// readings than ever before).

#include <algorithm>
#include <cmath>
#include <limits>
#include <new>
#include <vector>

#define WBC_API __attribute__((visibility("default")))

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kPi = 3.14159265358979323846;

struct V3 {
  double x, y, z;
};
struct Q4 {
  double w, x, y, z;
};

inline Q4 qmul(const Q4& a, const Q4& b) {
  return {a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
          a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
          a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
          a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w};
}
inline Q4 qconj(const Q4& q) { return {q.w, -q.x, -q.y, -q.z}; }

inline Q4 qexp(double x, double y, double z) {
  double th = std::sqrt(x * x + y * y + z * z);
  if (th < 1e-9) {
    double w = 1.0 - th * th / 8.0;
    return {w, 0.5 * x, 0.5 * y, 0.5 * z};
  }
  double s = std::sin(0.5 * th) / th;
  return {std::cos(0.5 * th), s * x, s * y, s * z};
}

inline V3 qlog(Q4 q) {
  double w = q.w, x = q.x, y = q.y, z = q.z;
  if (w < 0.0) {
    w = -w; x = -x; y = -y; z = -z;
  }
  double s = std::sqrt(x * x + y * y + z * z);
  if (s < 1e-12) return {2.0 * x, 2.0 * y, 2.0 * z};
  double k = 2.0 * std::atan2(s, w) / s;
  return {k * x, k * y, k * z};
}

inline V3 qrot(const Q4& q, const V3& v) {
  double tx = 2.0 * (q.y * v.z - q.z * v.y);
  double ty = 2.0 * (q.z * v.x - q.x * v.z);
  double tz = 2.0 * (q.x * v.y - q.y * v.x);
  return {v.x + q.w * tx + q.y * tz - q.z * ty, v.y + q.w * ty + q.z * tx - q.x * tz,
          v.z + q.w * tz + q.x * ty - q.y * tx};
}

inline V3 cross(const V3& a, const V3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double norm(const V3& v) { return std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z); }

V3 jr(const V3& x, const V3& v) {
  double th = norm(x);
  V3 xv = cross(x, v), xxv = cross(x, xv);
  double c1, c2;
  if (th < 1e-6) {
    c1 = 0.5; c2 = 1.0 / 6.0;
  } else {
    c1 = (1.0 - std::cos(th)) / (th * th);
    c2 = (th - std::sin(th)) / (th * th * th);
  }
  return {v.x - c1 * xv.x + c2 * xxv.x, v.y - c1 * xv.y + c2 * xxv.y, v.z - c1 * xv.z + c2 * xxv.z};
}

V3 jr_inv(const V3& x, const V3& v) {
  double th = norm(x);
  V3 xv = cross(x, v), xxv = cross(x, xv);
  double c;
  if (th < 1e-6) c = 1.0 / 12.0;
  else c = 1.0 / (th * th) - (1.0 + std::cos(th)) / (2.0 * th * std::sin(th));
  return {v.x + 0.5 * xv.x + c * xxv.x, v.y + 0.5 * xv.y + c * xxv.y, v.z + 0.5 * xv.z + c * xxv.z};
}

inline V3 clamp(const V3& v, double vmax) {
  double n = norm(v);
  if (n <= vmax) return v;
  double k = vmax / n;
  return {v.x * k, v.y * k, v.z * k};
}

struct State {
  V3 p, v, a;
  Q4 q;
  V3 w;
  double g;
};

const V3 kZero{0.0, 0.0, 0.0};

// One fitted chunk (wbc.trajectory._Piece).
struct Piece {
  int n = 0;
  double t_cut = -kInf;
  std::vector<double> t, g;
  std::vector<V3> c0, c1, c2, c3;  // spline p, b, c, d per interval (n == 1: one, p only)
  V3 p_end{};
  std::vector<Q4> q;
  std::vector<V3> phi, w;

  State eval(double tt) const {
    if (tt < t[0] || n == 1) return {c0[0], kZero, kZero, q[0], kZero, g[0]};
    if (tt >= t[n - 1]) return {p_end, kZero, kZero, q[n - 1], kZero, g[n - 1]};
    int i = int(std::upper_bound(t.begin(), t.end(), tt) - t.begin()) - 1;
    double u = tt - t[i];
    double dt = t[i + 1] - t[i];
    const V3 &p = c0[i], &b = c1[i], &c = c2[i], &d = c3[i];
    State s;
    s.p = {p.x + u * (b.x + u * (c.x + u * d.x)), p.y + u * (b.y + u * (c.y + u * d.y)),
           p.z + u * (b.z + u * (c.z + u * d.z))};
    s.v = {b.x + u * (2.0 * c.x + 3.0 * u * d.x), b.y + u * (2.0 * c.y + 3.0 * u * d.y),
           b.z + u * (2.0 * c.z + 3.0 * u * d.z)};
    s.a = {2.0 * c.x + 6.0 * u * d.x, 2.0 * c.y + 6.0 * u * d.y, 2.0 * c.z + 6.0 * u * d.z};
    double sf = u / dt;
    const V3& ph = phi[i];
    s.q = qmul(q[i], qexp(sf * ph.x, sf * ph.y, sf * ph.z));
    s.w = w[i];
    s.g = g[i] + sf * (g[i + 1] - g[i]);
    return s;
  }
};

State blend(const State& o, const State& nw, double x, double blend_s) {
  double x2 = x * x;
  double al = x2 * x * (10.0 - 15.0 * x + 6.0 * x2);
  double dal = 30.0 * x2 * (1.0 - x) * (1.0 - x);
  double ddal = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x);
  dal /= blend_s;
  ddal /= blend_s * blend_s;
  double be = 1.0 - al;
  State s;
  s.p = {be * o.p.x + al * nw.p.x, be * o.p.y + al * nw.p.y, be * o.p.z + al * nw.p.z};
  double dp0 = nw.p.x - o.p.x, dp1 = nw.p.y - o.p.y, dp2 = nw.p.z - o.p.z;
  s.v = {be * o.v.x + al * nw.v.x + dal * dp0, be * o.v.y + al * nw.v.y + dal * dp1,
         be * o.v.z + al * nw.v.z + dal * dp2};
  double dal2 = 2.0 * dal;
  s.a = {be * o.a.x + al * nw.a.x + dal2 * (nw.v.x - o.v.x) + ddal * dp0,
         be * o.a.y + al * nw.a.y + dal2 * (nw.v.y - o.v.y) + ddal * dp1,
         be * o.a.z + al * nw.a.z + dal2 * (nw.v.z - o.v.z) + ddal * dp2};
  V3 phi = qlog(qmul(qconj(o.q), nw.q));
  V3 aphi{al * phi.x, al * phi.y, al * phi.z};
  s.q = qmul(o.q, qexp(aphi.x, aphi.y, aphi.z));
  V3 dw{nw.w.x - o.w.x, nw.w.y - o.w.y, nw.w.z - o.w.z};
  V3 rphi = qrot(o.q, phi);
  if (dw.x == 0.0 && dw.y == 0.0 && dw.z == 0.0) {
    s.w = {o.w.x + dal * rphi.x, o.w.y + dal * rphi.y, o.w.z + dal * rphi.z};
  } else {
    V3 corr;
    if (norm(phi) < kPi - 1e-3) {
      V3 body = jr(aphi, jr_inv(phi, qrot(qconj(nw.q), dw)));
      corr = qrot(s.q, body);
    } else {
      corr = dw;
    }
    s.w = {o.w.x + dal * rphi.x + al * corr.x, o.w.y + dal * rphi.y + al * corr.y,
           o.w.z + dal * rphi.z + al * corr.z};
  }
  s.g = be * o.g + al * nw.g;
  return s;
}

// Settings (doubles, in this order; wbc/tick_core.py writes them).
enum TrajParam {
  T_BLEND, T_VMAX, T_WMAX, T_AMAX, T_JMAX, T_SHAPING, T_WZ, T_OMEGA, T_GMAX,
  T_CLAMP, T_REACH_X, T_REACH_Y, T_REACH_Z, T_REACH_R, T_FLOOR, N_TRAJ_PARAMS
};

// Output: T (16, row-major), v, w, a (3 each), gripper width, rate limited, clamped, the
// unclamped position (3) -> 30 doubles.
constexpr int kTrajOut = 30;

struct Traj {
  double prm[N_TRAJ_PARAMS] = {};
  std::vector<Piece> layers;
  bool has_lim = false;
  double lt = 0.0;
  V3 lp{}, lv{}, la{};
  Q4 lq{1.0, 0.0, 0.0, 0.0};
  double* out = nullptr;

  State eval(double t) const {
    const double blend_s = prm[T_BLEND];
    const int L = int(layers.size());
    int j = 0;
    for (int k = L - 1; k > 0; --k) {
      if (layers[k].t_cut + blend_s <= t) {
        j = k;
        break;
      }
    }
    State s = layers[j].eval(t);
    for (int k = j + 1; k < L; ++k) {
      const Piece& pc = layers[k];
      if (t <= pc.t_cut) break;
      s = blend(s, pc.eval(t), (t - pc.t_cut) / blend_s, blend_s);
    }
    return s;
  }

  // wbc.trajectory.TrajectoryBuffer._shape; a0 is the last output's acceleration.
  bool shape(double dt, V3& p, V3& v, V3& a, const V3& p0, const V3& v0, V3 a0) const {
    if (dt <= 0.0) {
      p = p0; v = v0; a = a0;
      return false;
    }
    const double om = prm[T_OMEGA], amax = prm[T_AMAX], jmax = prm[T_JMAX], vmax = prm[T_VMAX];
    double lag = (jmax < kInf && amax < kInf) ? amax / jmax : 0.0;
    double kv = lag == 0.0 ? 2.0 * om : std::min(2.0 * om, 0.5 / lag);
    double h = 0.5 * dt;
    double evx = v.x - v0.x - a.x * dt;
    double evy = v.y - v0.y - a.y * dt;
    double evz = v.z - v0.z - a.z * dt;
    double ex = p.x - p0.x - (v0.x + v.x) * h + evx * lag;
    double ey = p.y - p0.y - (v0.y + v.y) * h + evy * lag;
    double ez = p.z - p0.z - (v0.z + v.z) * h + evz * lag;
    const double wz = prm[T_WZ];
    ez = ez * wz;
    evz = evz * wz;
    V3 as{a.x, a.y, a.z * wz};
    a0 = {a0.x, a0.y, a0.z * wz};
    double en = std::sqrt(ex * ex + ey * ey + ez * ez);
    double kc = en * om * om <= 0.5 * amax ? om : std::sqrt(0.5 * amax / en);
    V3 ad{as.x + kv * (evx + kc * ex), as.y + kv * (evy + kc * ey), as.z + kv * (evz + kc * ez)};
    bool limited = false;
    V3 da{ad.x - a0.x, ad.y - a0.y, ad.z - a0.z};
    double dn = norm(da);
    double jstep = jmax * dt;
    if (dn > jstep) {
      double k = jstep / dn;
      ad = {a0.x + k * da.x, a0.y + k * da.y, a0.z + k * da.z};
      limited = true;
    }
    double an = norm(ad);
    if (an > amax) {
      ad = clamp(ad, amax);
      limited = true;
    }
    ad = {ad.x, ad.y, ad.z / wz};
    V3 vn{v0.x + ad.x * dt, v0.y + ad.y * dt, v0.z + ad.z * dt};
    if (norm(vn) > vmax) {
      vn = clamp(vn, vmax);
      limited = true;
    }
    V3 pn{p0.x + 0.5 * (v0.x + vn.x) * dt, p0.y + 0.5 * (v0.y + vn.y) * dt,
          p0.z + 0.5 * (v0.z + vn.z) * dt};
    if (limited && en < 1e-4 && norm(V3{v.x - vn.x, v.y - vn.y, v.z - vn.z}) < 1e-2)
      limited = false;
    p = pn; v = vn; a = ad;
    return limited;
  }

  // wbc.trajectory.TrajectoryBuffer.sample. 0: sampled; 1: empty; 2: not finite, no last
  // sample to hold.
  int sample(double t) {
    if (layers.empty()) return 1;
    State s = eval(t);
    V3 p = s.p, v = s.v, a = s.a, w = s.w;
    Q4 q = s.q;
    double g = s.g;
    const double vmax = prm[T_VMAX], wmax = prm[T_WMAX], amax = prm[T_AMAX];
    bool limited = false;
    double t_lim;
    if (!has_lim) {
      v = clamp(v, vmax);
      w = clamp(w, wmax);
      if (amax < kInf) a = clamp(a, amax);
      t_lim = t;
    } else {
      double dt = std::max(t - lt, 0.0);
      t_lim = std::max(t, lt);
      V3 d{p.x - lp.x, p.y - lp.y, p.z - lp.z};
      double dist = norm(d);
      double reach = vmax * dt;
      if (prm[T_SHAPING] != 0.0) {
        limited = shape(dt, p, v, a, lp, lv, la);
      } else if (dist > reach * (1.0 + 1e-9) + 1e-12) {
        double k = reach / dist;
        p = {lp.x + k * d.x, lp.y + k * d.y, lp.z + k * d.z};
        v = {vmax * d.x / dist, vmax * d.y / dist, vmax * d.z / dist};
        a = kZero;
        limited = true;
      } else {
        v = clamp(v, vmax);
      }
      if (lq.w * q.w + lq.x * q.x + lq.y * q.y + lq.z * q.z < 0.0) q = {-q.w, -q.x, -q.y, -q.z};
      V3 e = qlog(qmul(qconj(lq), q));
      double ang = norm(e);
      double rr = wmax * dt;
      if (ang > rr * (1.0 + 1e-9) + 1e-12) {
        double k = rr / ang;
        q = qmul(lq, qexp(k * e.x, k * e.y, k * e.z));
        V3 ew = qrot(lq, e);
        w = {wmax * ew.x / ang, wmax * ew.y / ang, wmax * ew.z / ang};
        limited = true;
      } else {
        w = clamp(w, wmax);
      }
    }
    double tot = 0.0 + p.x + p.y + p.z;
    tot = tot + (0.0 + v.x + v.y + v.z);
    tot = tot + (0.0 + a.x + a.y + a.z);
    tot = tot + (0.0 + q.w + q.x + q.y + q.z);
    tot = tot + (0.0 + w.x + w.y + w.z);
    tot = tot + g;
    if (!std::isfinite(tot)) {
      if (!has_lim) return 2;
      t_lim = lt;
      p = lp;
      q = lq;
      v = w = a = kZero;
      g = std::isfinite(g) ? std::min(std::max(g, 0.0), prm[T_GMAX]) : 0.0;
      limited = true;
    }
    has_lim = true;
    lt = t_lim; lp = p; lq = q; lv = v; la = a;
    write(p, q, v, w, a, g, limited);
    return 0;
  }

  void write(V3 p, const Q4& q, const V3& v, const V3& w, const V3& a, double g, bool limited) {
    double* o = out;
    o[27] = p.x; o[28] = p.y; o[29] = p.z;
    // The controller's reach clamp (wbc.controller.WholeBodyController._clamp).
    bool clamped = false;
    if (prm[T_CLAMP] != 0.0) {
      double dx = p.x - prm[T_REACH_X], dy = p.y - prm[T_REACH_Y], dz = p.z - prm[T_REACH_Z];
      double n = std::sqrt(dx * dx + dy * dy + dz * dz);
      double r = prm[T_REACH_R];
      if (n > r) {
        double k = r / n;
        p = {prm[T_REACH_X] + dx * k, prm[T_REACH_Y] + dy * k, prm[T_REACH_Z] + dz * k};
        clamped = true;
      }
      if (p.z < prm[T_FLOOR]) {
        p.z = prm[T_FLOOR];
        clamped = true;
      }
    }
    double nn = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z;
    double s = 2.0 / nn;
    const double W = q.w, X = q.x, Y = q.y, Z = q.z;
    o[0] = 1.0 - s * (Y * Y + Z * Z); o[1] = s * (X * Y - W * Z); o[2] = s * (X * Z + W * Y);
    o[3] = p.x;
    o[4] = s * (X * Y + W * Z); o[5] = 1.0 - s * (X * X + Z * Z); o[6] = s * (Y * Z - W * X);
    o[7] = p.y;
    o[8] = s * (X * Z - W * Y); o[9] = s * (Y * Z + W * X); o[10] = 1.0 - s * (X * X + Y * Y);
    o[11] = p.z;
    o[12] = o[13] = o[14] = 0.0;
    o[15] = 1.0;
    o[16] = v.x; o[17] = v.y; o[18] = v.z;
    o[19] = w.x; o[20] = w.y; o[21] = w.z;
    o[22] = a.x; o[23] = a.y; o[24] = a.z;
    o[25] = g;
    o[26] = (limited ? 1.0 : 0.0) + (clamped ? 2.0 : 0.0);
  }
};

// ---------------------------------------------------------------------------------------
// The slip monitor (wbc.slip.SlipMonitor).
// ---------------------------------------------------------------------------------------

enum SlipParam {
  S_FMIN, S_WARN, S_SPEED_WARN, S_REACT, S_LOSS_S, S_TAU, S_RELATCH, S_SETTLE_SPEED,
  S_SETTLE_S, S_YIELD_SPEED, S_YIELD_RAMP, N_SLIP_PARAMS
};

constexpr int kMaxFeet = 8;

struct Reading {
  double t;
  double p[kMaxFeet][2];
};

struct Slip {
  int n = 0;
  double prm[N_SLIP_PARAMS] = {};
  double latch[kMaxFeet][2] = {};
  std::vector<Reading> ring;  // the history, a ring of capacity ring.size()
  int head = 0, count = 0;
  double speed[kMaxFeet] = {};
  double still_since[kMaxFeet];  // NaN: None
  double lost_since[kMaxFeet];
  bool warned = false, reacted = false, established = false;
  double max_slip = 0.0;
  // in: t, feet (n, 3), force (n), kin contact (n), contact source (0 force, 1 kinematic,
  // 2 none: all in contact); out: see wbc_slip_bind.
  double* in = nullptr;
  double* out = nullptr;

  Slip() : ring(64) {
    for (int i = 0; i < kMaxFeet; ++i) still_since[i] = lost_since[i] = std::nan("");
  }
  Reading& at(int k) { return ring[(head + k) % int(ring.size())]; }
  void push(const Reading& r) {
    if (count == int(ring.size())) {  // grow (keeps the order): only past the longest window
      std::vector<Reading> grown(2 * ring.size());
      for (int k = 0; k < count; ++k) grown[k] = at(k);
      ring.swap(grown);
      head = 0;
    }
    ring[(head + count) % int(ring.size())] = r;
    ++count;
  }
  void pop() {
    head = (head + 1) % int(ring.size());
    --count;
  }
};

// ---------------------------------------------------------------------------------------
// The dynamic mode's command (wbc.controller.WholeBodyController._step after the QP, and
// wbc.gripper.GripperController.command): the QP's torques clipped so that feed-forward plus
// the damping term stay within the limits, the velocity target one control step ahead, the
// fingers' force-limited PD.
// ---------------------------------------------------------------------------------------

enum CmdParam { C_DT, C_GKP, C_GKD, C_FMAX, C_CLIP_TOL, N_CMD_PARAMS };

struct Cmd {
  int n = 0, nj = 0;
  std::vector<int> mi;           // spec index of each QP joint
  int gi[2] = {0, 0};            // spec index of each finger
  std::vector<double> kd_damp, lim;
  double glo[2] = {}, ghi[2] = {}, glim[2] = {};
  double prm[N_CMD_PARAMS] = {};
  double* in = nullptr;          // q (n), dq (n), width
  double* out = nullptr;         // block (5 n: q_des, dq_des, kp, kd, tau_ff), last tau (nj)
  const double* tau = nullptr;   // the QP core's output: tau (nj), qdd (nv)
  const double* qdd = nullptr;
};

}  // namespace

extern "C" {

// ---- the command ---------------------------------------------------------------------------

// n spec joints, nj QP joints at spec indices mi, fingers at gi (2); kd_damp, lim (nj);
// gripper lo, hi, lim (2 each); params: dt, finger kp, kd, force limit, clip tolerance.
WBC_API void* wbc_cmd_new(int n, int nj, const int* mi, const int* gi, const double* kd_damp,
                          const double* lim, const double* glo, const double* ghi,
                          const double* glim, const double* params) {
  Cmd* c = new (std::nothrow) Cmd();
  if (!c) return nullptr;
  c->n = n;
  c->nj = nj;
  c->mi.assign(mi, mi + nj);
  c->kd_damp.assign(kd_damp, kd_damp + nj);
  c->lim.assign(lim, lim + nj);
  for (int i = 0; i < 2; ++i) {
    c->gi[i] = gi[i];
    c->glo[i] = glo[i];
    c->ghi[i] = ghi[i];
    c->glim[i] = glim[i];
  }
  for (int i = 0; i < N_CMD_PARAMS; ++i) c->prm[i] = params[i];
  return c;
}

WBC_API void wbc_cmd_free(void* h) { delete static_cast<Cmd*>(h); }

WBC_API void wbc_cmd_bind(void* h, double* in, double* out, const double* tau, const double* qdd) {
  Cmd* c = static_cast<Cmd*>(h);
  c->in = in;
  c->out = out;
  c->tau = tau;
  c->qdd = qdd;
}

// Returns 1 if a torque was clipped, else 0.
WBC_API int wbc_cmd_dynamic(void* h) {
  Cmd* c = static_cast<Cmd*>(h);
  const int n = c->n, nj = c->nj;
  const double* q = c->in;
  const double* dq = c->in + n;
  const double width = c->in[2 * n];
  double* q_des = c->out;
  double* dq_des = q_des + n;
  double* kp = dq_des + n;
  double* kd = kp + n;
  double* tau_ff = kd + n;
  double* last = tau_ff + n;
  for (int i = 0; i < 5 * n; ++i) c->out[i] = 0.0;
  const double dt = c->prm[C_DT];
  double worst = 0.0, lim_max = 0.0;
  for (int k = 0; k < nj; ++k) {
    const int j = c->mi[k];
    double sv = c->qdd[6 + k] * dt;
    dq_des[j] = dq[j] + sv;
    kd[j] = c->kd_damp[k];
    double damp = c->kd_damp[k] * sv;
    double t = c->tau[k];
    double lo = -c->lim[k] - damp, hi = c->lim[k] - damp;
    double tf = std::min(std::max(t, lo), hi);
    tau_ff[j] = tf;
    worst = std::max(worst, std::fabs(tf - t));
    lim_max = std::max(lim_max, c->lim[k]);
    q_des[j] = q[j];
    last[k] = tf;
  }
  int flags = worst > c->prm[C_CLIP_TOL] * lim_max ? 1 : 0;
  // The fingers (wbc.gripper.GripperController.command).
  const double half = std::isfinite(width) ? 0.5 * width : 0.0;
  const double gkp = c->prm[C_GKP], gkd = c->prm[C_GKD], fmax = c->prm[C_FMAX];
  for (int i = 0; i < 2; ++i) {
    const int j = c->gi[i];
    double qi = q[j], dqi = dq[j];
    if (!(std::isfinite(qi) && std::isfinite(dqi))) {
      q_des[j] = dq_des[j] = kp[j] = kd[j] = 0.0;
      continue;
    }
    kp[j] = gkp;
    kd[j] = gkd;
    double li = c->glim[i];
    double damp = std::min(std::max(-gkd * dqi, -li), li);
    dq_des[j] = gkd > 0.0 ? dqi + damp / gkd : 0.0;
    double target = std::min(std::max(half, c->glo[i]), c->ghi[i]);
    double f = gkp * (target - qi);
    f = std::min(std::max(f, std::max(-fmax, -li - damp)), std::min(fmax, li - damp));
    q_des[j] = qi + f / gkp;
  }
  return flags;
}


// ---- trajectory ---------------------------------------------------------------------------

WBC_API void* wbc_traj_new(const double* params) {
  Traj* tr = new (std::nothrow) Traj();
  if (!tr) return nullptr;
  for (int i = 0; i < N_TRAJ_PARAMS; ++i) tr->prm[i] = params[i];
  return tr;
}

WBC_API void wbc_traj_free(void* h) { delete static_cast<Traj*>(h); }

// New settings (the reach clamp is set when the controller starts).
WBC_API void wbc_traj_configure(void* h, const double* params) {
  Traj* tr = static_cast<Traj*>(h);
  for (int i = 0; i < N_TRAJ_PARAMS; ++i) tr->prm[i] = params[i];
}

WBC_API int wbc_traj_out_size() { return kTrajOut; }

WBC_API void wbc_traj_bind(void* h, double* out) { static_cast<Traj*>(h)->out = out; }

// The layers, oldest first: ns[k] points each; data per layer: t_cut, t (n), then per
// interval (max(n - 1, 1)) p b c d (12), p_end (3), q wxyz (4 n), phi (3 (n - 1)),
// w (3 (n - 1)), g (n). keep_lim: 0 resets the limiter (a hold, a clear).
WBC_API void wbc_traj_set(void* h, int n_layers, const int* ns, const double* data, int keep_lim) {
  Traj* tr = static_cast<Traj*>(h);
  tr->layers.assign(size_t(n_layers), Piece());
  const double* d = data;
  for (int k = 0; k < n_layers; ++k) {
    Piece& pc = tr->layers[size_t(k)];
    const int n = ns[k];
    const int m = std::max(n - 1, 1);
    pc.n = n;
    pc.t_cut = *d++;
    pc.t.assign(d, d + n); d += n;
    pc.c0.resize(size_t(m)); pc.c1.resize(size_t(m)); pc.c2.resize(size_t(m)); pc.c3.resize(size_t(m));
    for (int i = 0; i < m; ++i) {
      pc.c0[i] = {d[0], d[1], d[2]};
      pc.c1[i] = {d[3], d[4], d[5]};
      pc.c2[i] = {d[6], d[7], d[8]};
      pc.c3[i] = {d[9], d[10], d[11]};
      d += 12;
    }
    pc.p_end = {d[0], d[1], d[2]}; d += 3;
    pc.q.resize(size_t(n));
    for (int i = 0; i < n; ++i, d += 4) pc.q[i] = {d[0], d[1], d[2], d[3]};
    pc.phi.resize(size_t(n - 1));
    for (int i = 0; i < n - 1; ++i, d += 3) pc.phi[i] = {d[0], d[1], d[2]};
    pc.w.resize(size_t(n - 1));
    for (int i = 0; i < n - 1; ++i, d += 3) pc.w[i] = {d[0], d[1], d[2]};
    pc.g.assign(d, d + n); d += n;
  }
  if (!keep_lim) tr->has_lim = false;
}

WBC_API void wbc_traj_reset(void* h) { static_cast<Traj*>(h)->has_lim = false; }

WBC_API int wbc_traj_sample(void* h, double t) { return static_cast<Traj*>(h)->sample(t); }

// ---- slip ---------------------------------------------------------------------------------

WBC_API void* wbc_slip_new(int n, const double* params) {
  if (n < 0 || n > kMaxFeet) return nullptr;
  Slip* s = new (std::nothrow) Slip();
  if (!s) return nullptr;
  s->n = n;
  for (int i = 0; i < N_SLIP_PARAMS; ++i) s->prm[i] = params[i];
  return s;
}

WBC_API void wbc_slip_free(void* h) { delete static_cast<Slip*>(h); }

// in: t, feet (3 n), force (n), kinematic contact (n, 0 / 1), contact source;
// out: slip (n), speed (n), contact (n), relatch (n), warn, react, warn foot, yield excess,
// largest displacement this tick, largest since the start, any foot without contact.
WBC_API void wbc_slip_bind(void* h, double* in, double* out) {
  Slip* s = static_cast<Slip*>(h);
  s->in = in;
  s->out = out;
}

// Latch the feet of the input buffer (all, or where which[i] != 0 when which is not null).
WBC_API void wbc_slip_latch(void* h, const double* which) {
  Slip* s = static_cast<Slip*>(h);
  const double* feet = s->in + 1;
  for (int i = 0; i < s->n; ++i) {
    if (!which || which[i] != 0.0) {
      s->latch[i][0] = feet[3 * i];
      s->latch[i][1] = feet[3 * i + 1];
    }
  }
  if (!which) {
    s->warned = s->reacted = s->established = false;
    s->head = s->count = 0;
  }
  for (int i = 0; i < s->n; ++i) s->still_since[i] = std::nan("");
}

WBC_API void wbc_slip_update(void* h) {
  Slip* s = static_cast<Slip*>(h);
  const int n = s->n;
  const double* in = s->in;
  const double* prm = s->prm;
  double* out = s->out;
  const double t = in[0];
  const double* feet = in + 1;
  const double* force = in + 1 + 3 * n;
  const double* kin = in + 1 + 4 * n;
  const int source = int(in[1 + 5 * n]);
  Reading r;
  r.t = t;
  for (int i = 0; i < n; ++i) {
    r.p[i][0] = feet[3 * i];
    r.p[i][1] = feet[3 * i + 1];
  }
  bool contact[kMaxFeet];
  for (int i = 0; i < n; ++i) {
    if (source == 0) contact[i] = force[i] >= prm[S_FMIN];  // NaN: no contact
    else if (source == 1) contact[i] = kin[i] != 0.0;
    else contact[i] = true;
  }
  if (!s->established) {
    bool all = true;
    for (int i = 0; i < n; ++i) all = all && contact[i];
    s->established = all;
    for (int i = 0; i < n; ++i) contact[i] = true;
  }
  double rx[kMaxFeet], ry[kMaxFeet];
  double mx = 0.0, my = 0.0;
  if (n) {
    double sx = 0.0, sy = 0.0;
    for (int i = 0; i < n; ++i) {
      rx[i] = r.p[i][0] - s->latch[i][0];
      ry[i] = r.p[i][1] - s->latch[i][1];
      sx += rx[i];
      sy += ry[i];
    }
    mx = sx / n;
    my = sy / n;
  }
  double slip[kMaxFeet];
  for (int i = 0; i < n; ++i) slip[i] = std::hypot(rx[i] - mx, ry[i] - my);
  s->push(r);
  while (s->count > 2 && s->at(1).t <= t - prm[S_TAU]) s->pop();
  const Reading& old = s->at(0);
  if (t - old.t >= 0.5 * prm[S_TAU] && n) {
    double dt = t - old.t;
    double dx[kMaxFeet], dy[kMaxFeet], sx = 0.0, sy = 0.0;
    for (int i = 0; i < n; ++i) {
      dx[i] = r.p[i][0] - old.p[i][0];
      dy[i] = r.p[i][1] - old.p[i][1];
      sx += dx[i];
      sy += dy[i];
    }
    double cx = sx / n, cy = sy / n;
    for (int i = 0; i < n; ++i) s->speed[i] = std::hypot(dx[i] - cx, dy[i] - cy) / dt;
  }
  const double* speed = s->speed;
  double m = 0.0;
  int im = 0;
  for (int i = 0; i < n; ++i) {
    if (i == 0 || slip[i] > m) {
      m = slip[i];
      im = i;
    }
  }
  s->max_slip = std::max(s->max_slip, m);
  bool lost_long = false, any_lost = false, moving = false;
  for (int i = 0; i < n; ++i) {
    if (contact[i]) {
      s->lost_since[i] = std::nan("");
      moving = moving || speed[i] > prm[S_SPEED_WARN];
    } else {
      any_lost = true;
      if (std::isnan(s->lost_since[i])) s->lost_since[i] = t;
      lost_long = lost_long || t - s->lost_since[i] > prm[S_LOSS_S];
    }
  }
  bool warn_now = s->warned ? (m > 0.7 * prm[S_WARN] || moving) : (m > prm[S_WARN] || moving);
  bool warn = warn_now && !s->warned;
  bool react_now = m > (s->reacted ? 0.7 : 1.0) * prm[S_REACT] || lost_long;
  bool react = react_now && !s->reacted;
  bool settled = true;
  for (int i = 0; i < n; ++i) {
    if (contact[i] && speed[i] < prm[S_SETTLE_SPEED]) {
      if (std::isnan(s->still_since[i])) s->still_since[i] = t;
      settled = settled && t - s->still_since[i] >= prm[S_SETTLE_S];
    } else {
      s->still_since[i] = std::nan("");
      settled = false;
    }
  }
  bool relatch = settled && m > prm[S_RELATCH];
  s->warned = warn_now;
  s->reacted = react_now;
  double ex = 0.0;
  if (std::isfinite(prm[S_YIELD_SPEED])) {
    double s_c = 0.0;
    bool any = false;
    for (int i = 0; i < n; ++i) {
      if (contact[i] && (!any || speed[i] > s_c)) {
        s_c = speed[i];
        any = true;
      }
    }
    ex = std::max(0.0, (s_c - prm[S_YIELD_SPEED]) / prm[S_YIELD_RAMP]);
  }
  if (any_lost) ex = std::max(ex, 1.0);
  for (int i = 0; i < n; ++i) {
    out[i] = slip[i];
    out[n + i] = speed[i];
    out[2 * n + i] = contact[i] ? 1.0 : 0.0;
    out[3 * n + i] = relatch ? 1.0 : 0.0;
  }
  double* o = out + 4 * n;
  o[0] = warn ? 1.0 : 0.0;
  o[1] = react ? 1.0 : 0.0;
  o[2] = double(im);
  o[3] = ex;
  o[4] = m;
  o[5] = s->max_slip;
  o[6] = any_lost ? 1.0 : 0.0;
}

WBC_API double wbc_slip_max(void* h) { return static_cast<Slip*>(h)->max_slip; }

WBC_API void wbc_slip_latched(void* h, double* xy) {
  Slip* s = static_cast<Slip*>(h);
  for (int i = 0; i < s->n; ++i) {
    xy[2 * i] = s->latch[i][0];
    xy[2 * i + 1] = s->latch[i][1];
  }
}

}  // extern "C"
