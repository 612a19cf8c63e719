"""legs_f2f.eval: results.json format, paired seeds, resume, table, plot, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from legs_f2f.eval import main


def _run(out: Path, *extra: str) -> int:
    return main(
        [
            "--scene",
            "carrot_handover",
            "--robot",
            "gripper",
            "--modes",
            "naive_async,vlash",
            "--policy",
            "expert",
            "--seed",
            "3",
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ]
    )


def test_eval_writes_results_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ev"
    assert _run(out, "--episodes", "1", "--sweep-total", "0.2,0.6") == 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4
    # a run killed mid-write leaves a torn line: it is ignored, and the resumed run adds the
    # missing episodes only
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"scene": "carrot_ha')
    assert _run(out, "--episodes", "2", "--sweep-total", "0.2,0.6") == 0
    assert "resuming: 4 episodes" in capsys.readouterr().out
    recs = [
        json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines() if x.endswith("}")
    ]
    assert len(recs) == 8
    # paired: every cell has seeds 3 and 4
    cells: dict[tuple, set] = {}
    for r in recs:
        cells.setdefault((r["mode"], r["latency_spec"]), set()).add(r["seed"])
    assert all(v == {3, 4} for v in cells.values()) and len(cells) == 4
    res = json.loads((out / "results.json").read_text())
    assert len(res) == 4
    r0 = res[0]
    assert set(r0) >= {
        "scene",
        "robot",
        "policy",
        "mode",
        "latency_s",
        "H",
        "episodes",
        "success_rate",
        "mean_execution_time_s",
        "failures",
    }
    assert r0["scene"] == "carrot_handover" and r0["robot"] == "gripper"
    assert r0["episodes"] == 2 and 0.0 <= r0["success_rate"] <= 1.0
    assert set(r0["latency_s"]) == {"obs", "inference", "controller"}
    assert sum(r0["latency_s"].values()) == pytest.approx(0.2)
    assert {r["H"] for r in res} == {2, 6}
    assert "| carrot_handover | gripper |" in (out / "results.md").read_text()
    assert (out / "success_vs_latency.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("args", "msg"),
    [
        (["--modes", "sync,warp"], "unknown mode 'warp'"),
        (["--scene", "nope"], "unknown scene 'nope'; valid scenes"),
        (["--latency", "0.1,0.2"], "three comma-separated delays"),
        (["--sweep-total", "0.1,x"], "--sweep-total: invalid comma-separated float list"),
        (["--policy", "learned"], "unknown policy 'learned'"),
    ],
)
def test_eval_bad_input_is_a_clear_error(tmp_path: Path, capsys, args: list[str], msg: str) -> None:
    argv = [
        "--scene",
        "carrot_handover",
        "--robot",
        "gripper",
        "--episodes",
        "1",
        "--out",
        str(tmp_path),
        "--no-progress",
        *args,
    ]
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


def test_eval_smoke_every_scene_every_mode(tmp_path: Path) -> None:
    """Every scene runs through eval in every mode (short episodes on the floating gripper),
    so a scene that only ``sim`` exercises cannot break ``eval`` (pullback_car's expert once
    read a field the planner's view hides)."""
    from legs_f2f.runtime.modes import MODES
    from legs_f2f.scenes import SCENES

    out = tmp_path / "smoke"
    argv = ["--scene", ",".join(SCENES), "--robot", "gripper", "--modes", ",".join(MODES)]
    argv += ["--episodes", "1", "--timeout-s", "0.8", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    res = json.loads((out / "results.json").read_text())
    assert {(r["scene"], r["mode"]) for r in res} == {(s, m) for s in SCENES for m in MODES}
    assert len(SCENES) == 6


def test_eval_flags_come_from_the_config(tmp_path: Path, capsys) -> None:
    """dt and chunk_len are flags (generated from EvalConfig) and are checked."""
    assert _run(tmp_path / "x", "--episodes", "1", "--chunk-len", "1") == 2
    assert "chunk_len must be an int in [2, 64]" in capsys.readouterr().err
    assert _run(tmp_path / "x", "--episodes", "1", "--dt", "5") == 2
    assert "dt must be in" in capsys.readouterr().err


def test_eval_policy_must_be_expert_or_a_directory(tmp_path: Path, capsys) -> None:
    assert _run(tmp_path / "x", "--episodes", "1", "--policy", str(tmp_path / "nope")) == 2
    err = capsys.readouterr().err
    assert "no such directory" in err and "'expert' or a directory" in err


def test_a_learned_evaluation_runs_torch_on_one_thread(tmp_path: Path) -> None:
    """Serial evaluation of a learned bundle keeps torch to one thread, as the Ray workers
    do: beside a training on the same two cores, spinning OpenMP threads made episodes ~20x
    slower."""
    import torch

    from legs_f2f.eval import EvalConfig, EvalWorker, config_dict

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        cfg = EvalConfig(
            scenes=("carrot_handover",),
            modes=("f2f",),
            policy="checkpoints/policy/carrot_handover",
            episodes=1,
            out=tmp_path,
        )
        EvalWorker(config=config_dict(cfg))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_episodes_of_a_run_reached_through_another_path_are_its_own(tmp_path: Path) -> None:
    """An episode's key holds the policy by its real path: a run moved behind a symlink
    resumes its episodes instead of running them again."""
    from legs_f2f.eval import _key

    real = tmp_path / "runs" / "study" / "policy" / "moving_banana"
    real.mkdir(parents=True)
    (tmp_path / "old").symlink_to(tmp_path / "runs" / "study")
    lat = {"obs": 0.125, "inference": 0.2, "controller": 0.05}
    rec = {"scene": "moving_banana", "robot": "ur5e", "mode": "f2f", "latency_s": lat}
    old = {**rec, "policy": str(tmp_path / "old" / "policy" / "moving_banana")}
    assert _key(old) == _key({**rec, "policy": str(real)})
    other = tmp_path / "runs" / "other"
    other.mkdir()
    assert _key({**rec, "policy": str(other)}) != _key(old)
    # a name (or a path that does not exist) is kept as it is
    assert _key({**rec, "policy": "expert"})[2] == "expert"
    assert _key({**rec, "policy": "gone/bundle"})[2] == "gone/bundle"


def test_episodes_are_kept_per_qp_backend_and_refused_cells_are_listed() -> None:
    """A record names the controller's QP backend ("auto" resolved), and a cell run with
    another one is another cell (a resumed run never mixes backends; records from before the
    field are PlaCo's). A refused cell's key lists as unavailable, with its plan_h."""
    from legs_f2f.eval import EvalConfig, _key, _record, _unavailable
    from wbc.controller import resolve_qp_backend

    cfg = EvalConfig(scenes=("moving_banana",), modes=("vlash",), episodes=1)
    task = {"scene": "moving_banana", "latency": 0, "mode": "vlash", "seed": 0}
    rec = _record(cfg, task, "ur5e", None)
    assert rec["qp_backend"] == resolve_qp_backend("auto") in ("core", "placo")
    assert _record(cfg, task, "gripper", None)["qp_backend"] is None
    old = {k: v for k, v in rec.items() if k != "qp_backend"}
    assert _key(old) == _key({**rec, "qp_backend": "placo"})
    assert _key({**rec, "qp_backend": "core"}) != _key({**rec, "qp_backend": "placo"})
    (u,) = _unavailable({_key(rec): "trained for H = 4"})
    assert u["mode"] == "vlash" and u["plan_h"] == "latency" and u["reason"] == "trained for H = 4"
