"""``python -m wbc.bench``: the controller's tick, timed where it runs, without a simulator.

    python -m wbc.bench --robot go2_saber [--recording FILE] [--repeats 3] [--pace none|sleep|spin]
        [--qp-backend placo|osqp|core] [--gc frozen|live|both] [--json OUT]

The robot's computer (a Jetson Orin) has ``pip install -e .[wbc]`` and no simulator, so the
controller is timed on a *tick recording*: every input the controller received in a closed-loop
run of the simulated robot (``python -m legs_f2f.wbc_bench --record FILE``), tick by tick: the
``LowState``, the pose-sensor readings that arrived, and the chunks added, in their order. The
replay feeds them to a fresh :class:`~wbc.controller.WholeBodyController` and times each
``step``, so the QP sees the states of a real motion (hold, step, figure-8, approach, push),
not one standing state.

Because the controller is deterministic, a replay with the recording's configuration on the
machine that recorded it reproduces the recorded commands bit for bit; the recording keeps a
sha256 over them and the replay reports whether its own commands match (on another CPU or
library build the last bits may differ, which changes nothing in the timing).

The recordings of both robots ship in ``robots/ROBOT/ticks.npz`` (found like the robot
models, ``LEGS_F2F_ROBOTS_DIR`` included). Output: tick p50 / p99 [us] per repeat and their
median, the per-term p50 (``estimator``, ``state``, ``trajectory``, ``qp``, ``qp_solve``,
``command``), the tick budget a rate leaves, and the commands check.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wbc.controller import ControllerConfig, WholeBodyController, resolve_qp_backend
from wbc.estimator import PoseMeasurement
from wbc.messages import EEChunk, MessageError, decode, encode
from wbc.protocol import LowCmd, LowState
from wbc.robots import robot_spec, robots_dir

FORMAT = "wbc-tick-recording"
VERSION = 1
TERMS = ("estimator", "state", "trajectory", "qp", "qp_solve", "command")
PACES = ("none", "sleep", "spin")
GOAL_US = {"p50": 150.0, "p99": 400.0}
"""The tick an Orin's slower cores need here for 500 Hz with margin (the onboard issue's)."""
_STATE = ("q", "dq", "tau", "imu_quat", "gyro", "accel", "foot_force")


class RecordingError(ValueError):
    """A tick recording that cannot be read or does not fit the robot."""


def default_recording(robot: str) -> Path:
    """Where the shipped recording of ``robot`` lies (``robots/ROBOT/ticks.npz``)."""
    return robots_dir() / robot / "ticks.npz"


def _cmd_bytes(cmd: LowCmd) -> bytes:
    return b"".join(
        np.ascontiguousarray(a, dtype="<f8").tobytes()
        for a in (cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff)
    )


class TickRecorder:
    """Collects a controller's inputs tick by tick (the closed-loop side calls it).

    Call :meth:`chunk` for every chunk offered to the controller (before the tick's ``step``,
    accepted or not), :meth:`tick` with each ``step``'s arguments and the command it returned,
    then :meth:`save`.
    """

    def __init__(self, robot: str, config: ControllerConfig, T_odom_base0: np.ndarray) -> None:
        self.robot = robot
        self.config = config
        self.T0 = np.array(T_odom_base0, dtype=float)
        self._rows: dict[str, list] = {k: [] for k in ("t", *_STATE)}
        self._poses: list[tuple[int, float, float, np.ndarray]] = []
        self._chunks: list[tuple[int, float, bytes]] = []
        self._sha = hashlib.sha256()
        self.joint_names: tuple[str, ...] | None = None

    @property
    def n_ticks(self) -> int:
        return len(self._rows["t"])

    def chunk(self, chunk: EEChunk, now: float) -> None:
        self._chunks.append((self.n_ticks, float(now), encode(chunk)))

    def tick(self, ls: LowState, poses, cmd: LowCmd) -> None:
        if self.joint_names is None:
            self.joint_names = tuple(ls.joint_names)
        elif tuple(ls.joint_names) != self.joint_names:
            raise RecordingError("the joint order changed during the recording")
        self._rows["t"].append(float(ls.t))
        for k in _STATE:
            self._rows[k].append(np.asarray(getattr(ls, k), dtype=float))
        for p in poses:
            self._poses.append((self.n_ticks - 1, p.t_capture, p.t_arrival, p.T_odom_base))
        self._sha.update(_cmd_bytes(cmd))

    def save(self, path: Path | str, source: str = "") -> Path:
        """Write the recording (compressed ``.npz``, no pickle); returns its path."""
        if self.n_ticks == 0 or self.joint_names is None:
            raise RecordingError("nothing recorded")
        cfg = self.config
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "mode": cfg.mode,
            "qp_backend": resolve_qp_backend(cfg.qp_backend),
            "control_dt": cfg.control_dt,
            # Bit-exact replay needs the very configuration; only the defaults of a mode and
            # backend are rebuilt by the replay, so a recording says whether it used them.
            "default_config": cfg == ControllerConfig(mode=cfg.mode, qp_backend=cfg.qp_backend),
            "T_odom_base0": self.T0.tolist(),
            "n_ticks": self.n_ticks,
            "commands_sha256": self._sha.hexdigest(),
            "source": source,
        }
        blob = b"".join(c for _, _, c in self._chunks)
        off = np.cumsum([0] + [len(c) for _, _, c in self._chunks]).astype(np.int64)
        arrays = {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}
        arrays["foot_force"] = arrays["foot_force"].reshape(self.n_ticks, -1)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            pose_tick=np.array([p[0] for p in self._poses], dtype=np.int64),
            pose_t=np.array([(p[1], p[2]) for p in self._poses], dtype=float).reshape(-1, 2),
            pose_T=np.array([p[3] for p in self._poses], dtype=float).reshape(-1, 4, 4),
            chunk_tick=np.array([c[0] for c in self._chunks], dtype=np.int64),
            chunk_now=np.array([c[1] for c in self._chunks], dtype=float),
            chunk_offsets=off,
            chunk_bytes=np.frombuffer(blob, dtype=np.uint8),
            **arrays,
        )
        tmp.replace(path)
        return path


@dataclass(frozen=True)
class Recording:
    """A loaded tick recording (see :class:`TickRecorder`)."""

    meta: dict
    states: list[LowState]
    poses: list[tuple[PoseMeasurement, ...]]
    chunks: dict[int, list[tuple[float, EEChunk]]]

    @property
    def robot(self) -> str:
        return self.meta["robot"]


def load_recording(path: Path | str) -> Recording:
    """Read and check a recording; every problem is a :class:`RecordingError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(
            f"no tick recording at {path} (make one with `python -m legs_f2f.wbc_bench "
            f"--robot ROBOT --record {path}`)"
        )
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(bytes(z["meta"]).decode())
        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise RecordingError(
                f"{path} is not a {FORMAT} v{VERSION} (format {meta.get('format')!r}, "
                f"version {meta.get('version')!r})"
            )
        n, names = int(meta["n_ticks"]), tuple(meta["joint_names"])
        arr = {k: np.asarray(z[k], dtype=float) for k in ("t", *_STATE)}
        for k in ("q", "dq", "tau"):
            if arr[k].shape != (n, len(names)):
                raise RecordingError(f"{path}: {k} has shape {arr[k].shape}, not {(n, len(names))}")
        states = [
            LowState(
                t=float(arr["t"][i]),
                joint_names=names,
                **{k: arr[k][i] for k in _STATE},
            )
            for i in range(n)
        ]
        poses: list[list[PoseMeasurement]] = [[] for _ in range(n)]
        for i, (tc, ta), T in zip(z["pose_tick"], z["pose_t"], z["pose_T"], strict=True):
            poses[int(i)].append(PoseMeasurement(t_capture=tc, t_arrival=ta, T_odom_base=T))
        chunks: dict[int, list[tuple[float, EEChunk]]] = {}
        off, blob = z["chunk_offsets"], z["chunk_bytes"].tobytes()
        for j, (i, now) in enumerate(zip(z["chunk_tick"], z["chunk_now"], strict=True)):
            msg = decode(blob[off[j] : off[j + 1]])
            if not isinstance(msg, EEChunk):
                raise RecordingError(f"{path}: chunk {j} decodes to a {type(msg).__name__}")
            chunks.setdefault(int(i), []).append((float(now), msg))
    except RecordingError:
        raise
    except (KeyError, ValueError, OSError, MessageError, TypeError) as e:
        raise RecordingError(f"{path} is not a readable tick recording: {e}") from None
    return Recording(meta=meta, states=states, poses=[tuple(p) for p in poses], chunks=chunks)


def replay(rec: Recording, config: ControllerConfig | None = None, gc_frozen: bool = True,
           pace: str = "none") -> dict:  # fmt: skip
    """Feed a recording to a fresh controller once; per-tick times and the commands check.

    Args:
        config: the controller's settings (None: the recording's mode and backend, defaults).
        gc_frozen: as ``wbc.serve`` runs (its default): the collector frozen and disabled while
            ticking, a young-generation collection once a second of robot time between ticks.
            False: the collector live, running inside ticks as it likes.
        pace: ``none``: the ticks back to back (hot caches); ``sleep``: each tick at its slot
            of the controller's rate in real time, sleeping in between as ``wbc.serve`` does
            (the tick then starts on cold caches and a core waking from idle); ``spin``:
            the same, busy-waiting (``wbc.serve --spin``).

    Returns:
        ``tick_us`` (per-tick array), ``terms_us`` (name -> array), ``commands_match`` (True /
        False, or None when the configuration is not the recording's) and ``refused`` chunks.
    """
    m = rec.meta
    own = ControllerConfig(mode=m["mode"], qp_backend=m["qp_backend"])
    cfg = config or own
    spec = robot_spec(rec.robot)
    if tuple(spec.joint_names) != tuple(m["joint_names"]):
        raise RecordingError(
            f"the recording's joints are not {rec.robot}'s (recorded for another model build)"
        )
    if abs(cfg.control_dt - m["control_dt"]) > 1e-12:
        raise RecordingError(
            f"control_dt {cfg.control_dt} s is not the recording's {m['control_dt']} s"
        )
    ctrl = WholeBodyController(spec, cfg, T_odom_base0=np.array(m["T_odom_base0"]))
    n = len(rec.states)
    tick = np.empty(n)
    terms = {k: np.zeros(n) for k in TERMS}
    sha = hashlib.sha256()
    per_s = max(1, int(round(1.0 / cfg.control_dt)))
    gc.collect()
    if gc_frozen:
        gc.freeze()
        gc.disable()
    try:
        _ticks(ctrl, rec, tick, terms, sha, per_s if gc_frozen else 0, pace, cfg.control_dt)
    finally:
        if gc_frozen:
            gc.enable()
            gc.unfreeze()
    match = None
    if cfg == own and m.get("default_config"):
        match = sha.hexdigest() == m["commands_sha256"]
    return {
        "tick_us": tick * 1e6,
        "terms_us": {k: v * 1e6 for k, v in terms.items()},
        "commands_match": match,
        "refused": ctrl.stats.refused_chunks + ctrl.stats.deferred_chunks,
        "qp_failures": ctrl.stats.qp_failures,
    }


def _ticks(ctrl, rec: Recording, tick, terms, sha, collect_every: int, pace: str = "none",
           period: float = 0.002) -> None:  # fmt: skip
    perf = time.perf_counter
    sleep = time.sleep
    next_t = perf()
    for i, (ls, poses) in enumerate(zip(rec.states, rec.poses, strict=True)):
        if collect_every and i % collect_every == collect_every - 1:
            gc.collect(0)  # wbc.serve's once-a-second young collection, between ticks
        for now, ch in rec.chunks.get(i, ()):
            try:
                ctrl.add_chunk(ch, now)
            except ValueError:  # ChunkError / ChunkDeferred: counted, as in the recorded run
                pass
        if pace != "none":  # real time: wait for the tick's slot as the served loop does
            next_t += period
            if pace == "sleep":
                d = next_t - perf()
                if d > 0:
                    sleep(d)
            else:
                while perf() < next_t:
                    pass
        t0 = perf()
        cmd = ctrl.step(ls, poses)
        tick[i] = perf() - t0
        tm = ctrl.timing
        for k in TERMS:
            terms[k][i] = tm.get(k, 0.0)
        sha.update(_cmd_bytes(cmd))


def _pct(a: np.ndarray, q: float) -> float:
    return round(float(np.percentile(a, q)), 1)


def bench(rec: Recording, config: ControllerConfig | None = None, repeats: int = 3,
          warmup: int = 50, gc_frozen: bool = True, pace: str = "none") -> dict:  # fmt: skip
    """``repeats`` replays; the JSON-ready summary (medians over the repeats)."""
    if pace not in PACES:
        raise ValueError(f"pace must be one of {PACES}, got {pace!r}")
    runs = []
    for _ in range(repeats):
        r = replay(rec, config, gc_frozen=gc_frozen, pace=pace)
        tk = r["tick_us"][warmup:]
        runs.append(
            {
                "tick_p50": _pct(tk, 50),
                "tick_p99": _pct(tk, 99),
                "terms_p50": {k: _pct(v[warmup:], 50) for k, v in r["terms_us"].items()},
                "commands_match": r["commands_match"],
                "qp_failures": r["qp_failures"],
            }
        )
    med = statistics.median
    return {
        "robot": rec.robot,
        "ticks": len(rec.states),
        "repeats": runs,
        "tick_us": {
            "p50": round(med(r["tick_p50"] for r in runs), 1),
            "p99": round(med(r["tick_p99"] for r in runs), 1),
        },
        "terms_p50_us": {k: round(med(r["terms_p50"][k] for r in runs), 1) for k in TERMS},
        "commands_match": runs[0]["commands_match"],
        "gc": "frozen" if gc_frozen else "live",
        "pace": pace,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wbc.bench", description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    p.add_argument("--recording", type=Path, default=None, help="default: robots/ROBOT/ticks.npz")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--qp-backend", default=None, choices=("placo", "osqp", "core"))
    p.add_argument("--rate", type=float, default=500.0, help="tick rate for the budget [Hz]")
    p.add_argument(
        "--gc",
        default="frozen",
        choices=("frozen", "live", "both"),
        help="the garbage collector as wbc.serve runs it (frozen), live, or both in turn",
    )
    p.add_argument(
        "--pace",
        default="none",
        choices=PACES,
        help="none: ticks back to back; sleep / spin: each at its slot in real time, sleeping "
        "(as wbc.serve) or busy-waiting (wbc.serve --spin) in between",
    )
    p.add_argument("--json", type=Path, default=None, help="write the summary here")
    a = p.parse_args(argv)
    if a.repeats < 1:
        p.error(f"--repeats must be >= 1, got {a.repeats}")
    if not a.rate > 0:
        p.error(f"--rate must be > 0, got {a.rate}")
    path = a.recording or default_recording(a.robot)
    try:
        rec = load_recording(path)
        if rec.robot != a.robot:
            raise RecordingError(f"{path} is a recording of {rec.robot}, not {a.robot}")
        # The controller's default backend unless one is named; the recording's own
        # configuration (commands compared bit for bit) when that is the recording's.
        backend = resolve_qp_backend(a.qp_backend or "auto")
        cfg = None
        if backend != rec.meta["qp_backend"]:
            cfg = ControllerConfig(mode=rec.meta["mode"], qp_backend=backend)
        modes = {"frozen": (True,), "live": (False,), "both": (True, False)}[a.gc]
        outs = [bench(rec, cfg, repeats=a.repeats, gc_frozen=g, pace=a.pace) for g in modes]
    except RecordingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for out in outs:
        out["qp_backend"] = backend
        out["budget_us"] = round(1e6 / a.rate, 1)
        out["recording"] = str(path)
        out["goal_us"] = GOAL_US
        out["goal_met"] = {q: out["tick_us"][q] <= g for q, g in GOAL_US.items()}
        _report(out, a.rate)
    if a.json:
        a.json.write_text(json.dumps(outs[0] if len(outs) == 1 else outs, indent=1) + "\n")
    return 0


_MATCH = {
    True: "identical to the recorded run's (bit for bit)",
    False: "differ from the recorded run's (another CPU, build or configuration)",
    None: "not compared (not the recording's configuration)",
}


def _report(out: dict, rate: float) -> None:
    for i, r in enumerate(out["repeats"]):
        print(f"replay {i}: tick p50 {r['tick_p50']:7.1f} p99 {r['tick_p99']:7.1f} us")
    t = out["tick_us"]
    print(
        f"{out['robot']}, {out['qp_backend']}, gc {out['gc']}, pace {out['pace']}, "
        f"{out['ticks']} ticks x "
        f"{len(out['repeats'])}: tick p50 {t['p50']:.1f} us, p99 {t['p99']:.1f} us (budget at "
        f"{rate:g} Hz: {out['budget_us']:.0f} us)"
    )
    print("  terms p50 [us]: " + ", ".join(f"{k} {v:.1f}" for k, v in out["terms_p50_us"].items()))
    print(
        "  goal on this machine: "
        + ", ".join(
            f"{q} <= {g:.0f} us {'met' if t[q] <= g else f'missed ({t[q] / g:.1f}x)'}"
            for q, g in GOAL_US.items()
        )
    )
    print("  commands: " + _MATCH[out["commands_match"]])


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "Recording",
    "RecordingError",
    "TickRecorder",
    "bench",
    "default_recording",
    "load_recording",
    "main",
    "replay",
]
