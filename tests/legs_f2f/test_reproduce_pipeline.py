"""legs_f2f.reproduce end to end at --tiny, its resume / redo rules, the results page, and
DDP training under torchrun (gloo, 2 CPU processes) on the tiny run's store."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from legs_f2f.reproduce import TINY, Pipeline, StudyError, StudySettings, main
from legs_f2f.results_page import wilson

SCENE = "moving_banana"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, Path, str]:
    """One tiny study of moving_banana, every stage; (run, page dir, its output)."""
    root = tmp_path_factory.mktemp("study")
    run, page = root / "run", root / "docs"
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(
            ["--scene", SCENE, "--out", str(run), "--tiny", "--no-progress"]
            + ["--page-dir", str(page)]
        )
    assert rc == 0, buf.getvalue()[-3000:]
    return run, page, buf.getvalue()


def test_tiny_study_runs_every_stage_and_records_it(tiny_run) -> None:
    run, page, out = tiny_run
    for i, s in enumerate(("collect", "flow", "train", "eval", "page")):
        assert f"== stage {i + 1}/5: {s}" in out
    man = json.loads((run / "manifest.json").read_text())["stages"]
    assert man["collect"][SCENE]["status"] == "done" and man["collect"][SCENE]["episodes"] == 3
    assert set(man["flow"]) == {"full"}  # no no_heatmap row in this scene's ablations
    want = {f"{SCENE}/{v}" for v in ("umi", "mf_umi", "vlash", "f2f_ap", "no_future_state")}
    assert set(man["train"]) == want and all(x["status"] == "done" for x in man["train"].values())
    assert {"main", "sweep", "ablation_no_future_state"} == {k.split("/")[1] for k in man["eval"]}
    # every mode is served at the trained H (the oracle too: f2f_ap fed the labelled flow)
    assert not man["eval"][f"{SCENE}/main"]["unavailable"]
    main_res = json.loads((run / "eval" / SCENE / "main" / "results.json").read_text())
    assert "oracle" in {r["mode"] for r in main_res}
    # the future-aware checkpoints are trained for H = 4: at the sweep's other latency
    # (H = 2) they still plan with 4, and the record says so
    sweep = json.loads((run / "eval" / SCENE / "sweep" / "results.json").read_text())
    assert sorted((r["mode"], r["H"], r.get("H_latency", r["H"])) for r in sweep) == [
        ("f2f", 4, 2),
        ("f2f", 4, 4),
        ("naive_async", 2, 2),
        ("naive_async", 4, 4),
        ("vlash", 4, 2),
        ("vlash", 4, 4),
    ]
    assert all(r["plan_h"] == "trained" for r in sweep)
    assert json.loads((run / "eval" / SCENE / "sweep" / "unavailable.json").read_text()) == []
    assert "eval     3/3 done" in out and "modes unavailable: oracle" not in out
    # every checkpoint checked open loop on its held-out episode, against its own weights
    ol = man["open_loop"]
    assert set(ol) == want and "open_loop 5/5 done" in out
    for name, it in ol.items():
        m = it["metrics"]
        assert it["status"] == "done" and m["weights"] == man["train"][name]["weights"]
        assert m["samples"] >= 1 and m["split"] == "val"
        assert 0.0 <= m["chunk_err_cm"] < 1e3 and 0.0 <= m["gripper_err_mm"] < 1e4
    assert f"[open_loop] {SCENE}/f2f_ap: chunk error" in out


def test_open_loop_check_refuses_another_flow_or_split(tiny_run, tmp_path: Path) -> None:
    from policy.diffusion.checkpoint import read_config
    from policy.diffusion.dataset import DataConfig, load_episodes
    from policy.diffusion.open_loop import OpenLoopError, checkpoint_open_loop

    run, _, _ = tiny_run
    ckpt = run / "policy" / SCENE / "f2f_ap"
    cache = next((run / "work" / SCENE).iterdir()) / "cache"
    m = checkpoint_open_loop(ckpt, cache=cache, max_samples=3)
    assert m["samples"] <= 3 and m["variant"] == "f2f_ap"
    # the same figures when the frames are read once by the caller (the pipeline's path)
    ep = load_episodes(read_config(ckpt)["data"]["stores"], DataConfig(), flow=True)
    assert checkpoint_open_loop(ckpt, episodes=ep, cache=cache, max_samples=3) == m
    other = tmp_path / "f2f"
    shutil.copytree(run / "flow2future" / "full", other)
    w = other / "model.safetensors"
    w.write_bytes(w.read_bytes()[:-1] + bytes([w.read_bytes()[-1] ^ 1]))
    with pytest.raises(OpenLoopError, match="another checkpoint"):
        checkpoint_open_loop(ckpt, flow2future=other, cache=cache)
    two = load_episodes(read_config(ckpt)["data"]["stores"], DataConfig(val_episodes=2), flow=True)
    with pytest.raises(OpenLoopError, match="not the training's"):
        checkpoint_open_loop(ckpt, episodes=two, cache=cache)
    # frames said to be other than the training's are held out as given
    assert checkpoint_open_loop(ckpt, episodes=two, cache=cache, own_data=False)["samples"] > 0
    with pytest.raises(OpenLoopError, match="split"):
        checkpoint_open_loop(ckpt, cache=cache, split="test")


def test_rerun_skips_what_is_done_and_redoes_what_changed(tiny_run, capsys) -> None:
    run, page, _ = tiny_run
    before = json.loads((run / "manifest.json").read_text())["stages"]
    assert main(["--scene", SCENE, "--out", str(run), "--tiny", "--no-progress", "--page-dir",
                 str(page), "--stages", "collect,flow,train,eval"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "training" not in out and "collecting" not in out and "episodes, modes" not in out
    assert out.count("done, skipped") == 1 + 1 + 5 + 3 + 7  # + the strip of each mode
    # more evaluation episodes: only the evaluations run again, nothing is retrained
    pipe = Pipeline(
        out=run,
        scenes=(SCENE,),
        settings=replace(TINY, eval_episodes=2, sweep_scenes=(), modes=("naive_async",)),
        progress=False,
        page_dir=page,
    )
    pipe.run(("train", "eval"))
    out = capsys.readouterr().out
    assert "training" not in out and f"[eval] {SCENE}/main: 2 episodes" in out
    after = json.loads((run / "manifest.json").read_text())["stages"]
    assert after["train"] == before["train"]
    res = json.loads((run / "eval" / SCENE / "main" / "results.json").read_text())
    assert [(r["mode"], r["episodes"]) for r in res] == [("naive_async", 2)]
    pipe.run(("eval",))  # and now that is done too
    assert "episodes, modes" not in capsys.readouterr().out
    only = Pipeline(out=run, scenes=(SCENE,), settings=pipe.settings, progress=False,
                    page_dir=page, eval_groups=("ablation",))  # fmt: skip
    only.run(("eval",))  # the ablation rows alone: neither the main table nor the sweep
    out = capsys.readouterr().out
    assert f"{SCENE}/ablation_no_future_state: done, skipped" in out
    assert f"{SCENE}/main:" not in out and f"{SCENE}/sweep:" not in out
    # only the episode count grows: the episodes already run are kept, the next seed runs
    more = replace(pipe.settings, eval_episodes=3)
    Pipeline(out=run, scenes=(SCENE,), settings=more, progress=False, page_dir=page).run(("eval",))
    out = capsys.readouterr().out
    assert f"[eval] {SCENE}/main: 3 episodes" in out and "resuming: 2 episodes" in out
    res = json.loads((run / "eval" / SCENE / "main" / "results.json").read_text())
    assert [(r["mode"], r["episodes"]) for r in res] == [("naive_async", 3)]


def test_results_page_shows_tables_intervals_and_what_is_missing(tiny_run) -> None:
    run, page, _ = tiny_run
    text = (page / "results.md").read_text()
    assert "--tiny" in text and "## Comparison at the paper's latency" in text
    assert "| moving_banana | gripper | f2f | 0/1 = 0.00 [0.00, 0.79] |" in text or (
        "| moving_banana | gripper | f2f | 1/1 = 1.00 [0.21, 1.00] |" in text
    )
    assert "moving_banana `oracle`" not in text
    assert "carrot_handover: not in this run's scenes" in text
    assert "| no future state |" in text and "5/20 = 0.25" in text  # the paper beside ours
    assert "Video strips" in text and "![f2f](figures/strip_f2f.png)" in text
    assert "## Open loop" in text and f"| {SCENE} | f2f_ap | " in text
    assert "wrist view ô(t+H)" in text and "![oracle](figures/strip_oracle.png)" in text
    assert (page / "figures" / "strip_f2f.png").stat().st_size > 5000
    for f in ("success_vs_latency.png", "success_by_task.png"):
        assert (page / "figures" / f).stat().st_size > 5000


def test_wilson_interval_and_settings_checks() -> None:
    lo, hi = wilson(5, 10)
    assert abs(lo - 0.2366) < 1e-3 and abs(hi - 0.7634) < 1e-3
    assert wilson(0, 1)[0] == 0.0 and abs(wilson(0, 1)[1] - 0.7935) < 1e-3
    with pytest.raises(StudyError, match="overlap"):
        StudySettings(eval_seed=5)
    with pytest.raises(StudyError, match="ablation row"):
        StudySettings(ablations=(("moving_banana", ("nope",)),))
    assert main(["--scene", "nope", "--out", "/tmp/x"]) == 2


def test_settings_overrides_are_checked_and_a_run_keeps_its_settings(
    tiny_run, tmp_path: Path, capsys
) -> None:
    from legs_f2f.reproduce import _base_settings, parse_set

    s = StudySettings().with_overrides(
        parse_set(["train_steps=6000", "sweep_total=[0.2, 0.4]", "eval_robot=gripper"])
        | {"ablations": [["moving_banana", ["two_points"]]], "sweep_episodes": 20}
    )
    assert (s.train_steps, s.sweep_total, s.eval_robot) == (6000, (0.2, 0.4), "gripper")
    assert s.ablations == (("moving_banana", ("two_points",)),)
    assert (s.episodes_of("sweep"), s.episodes_of("main")) == (20, 50)
    assert StudySettings().episodes_of("sweep") == 50
    assert parse_set(["modes=sync,f2f"]) == {"modes": "sync,f2f"}
    assert StudySettings().with_overrides({"modes": "sync,f2f"}).modes == ("sync", "f2f")
    for bad, msg in (
        ({"nope": 1}, "unknown study setting.*nope"),
        ({"train_steps": "many"}, "train_steps must be an int"),
        ({"sweep_total": ["a"]}, "sweep_total must be a list of float"),
        ({"sweep_episodes": 0}, "sweep_episodes must be an int >= 1"),
        ({"collect_seed": 10030, "eval_episodes": 20, "sweep_episodes": 40}, "sweep seeds"),
        ({"modes": ["warp"]}, "unknown mode"),
        ({"eval_robot": "nope"}, "eval_robot must be None"),
        ({"eval_timeout_s": "x"}, "eval_timeout_s must be None or in"),
    ):
        with pytest.raises(StudyError, match=msg):
            StudySettings().with_overrides(bad)
    with pytest.raises(StudyError, match="KEY=VALUE"):
        parse_set(["train_steps"])
    # a rerun without flags takes the run's recorded settings, not the defaults
    run, _, _ = tiny_run
    got, source = _base_settings(run, tiny=False)
    recorded = json.loads((run / "study.json").read_text())
    assert "study.json" in source and {"scenes": [SCENE], **got.to_dict()} == recorded
    assert _base_settings(tmp_path / "new", tiny=False)[0] == StudySettings()
    # bad flags end in one line on stderr, and nothing of the run is touched
    before = (run / "manifest.json").read_text()
    assert main(["--scene", SCENE, "--out", str(run), "--eval-groups", "main,nope"]) == 2
    assert main(["--scene", SCENE, "--out", str(run), "--set", "nope=1"]) == 2
    assert main(["--scene", SCENE, "--out", str(run), "--settings", str(tmp_path / "x")]) == 2
    (tmp_path / "list.json").write_text("[1]")
    assert (
        main(["--scene", SCENE, "--out", str(run), "--settings", str(tmp_path / "list.json")]) == 2
    )
    err = capsys.readouterr().err
    assert "unknown study setting(s) nope" in err and "--settings" in err
    assert "--eval-groups 'main,nope'" in err and "must hold a JSON object" in err
    assert (run / "manifest.json").read_text() == before
    assert json.loads((run / "study.json").read_text()) == recorded


@pytest.mark.ddp
def test_torchrun_two_process_training_on_cpu(tiny_run, tmp_path: Path) -> None:
    run, _, _ = tiny_run
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    out = tmp_path / "ddp" / "umi"
    cmd = [torchrun, "--nproc-per-node", "2", "-m", "policy.diffusion.train"]
    cmd += ["--data", str(run / "data" / f"{SCENE}.zarr"), "--variant", "umi", "--out", str(out)]
    cmd += ["--steps", "3", "--backbone-steps", "2", "--batch-size", "4", "--per-episode", "2"]
    cmd += ["--val-every", "3", "--val-episodes", "1", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, check=False)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["world_size"] == 2 and cfg["train"]["steps"] == 3
    assert r.stdout.count("wrote ") == 1  # rank 0 alone writes


def test_two_invocations_on_one_run_keep_each_others_items(tmp_path: Path) -> None:
    from legs_f2f.reproduce import Manifest

    path = tmp_path / "manifest.json"
    a, b = Manifest(path), Manifest(path)
    a.set("train", "s/umi", status="done", inputs="x")
    b.set("eval", "s/main", status="done", inputs="y")  # b never read a's item itself
    on_disk = json.loads(path.read_text())["stages"]
    assert on_disk["train"]["s/umi"]["status"] == "done" and "s/main" in on_disk["eval"]
    assert b.is_done("train", "s/umi", "x")  # read again before deciding
    # an item another live invocation is running is busy; one whose process died is not
    a.set("train", "s/f2f_ap", status="running", pid=os.getppid(), inputs="z")
    assert b.busy("train", "s/f2f_ap") == os.getppid()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    a.set("train", "s/f2f_ap", status="running", pid=dead.pid, inputs="z")
    b.reload()
    assert b.busy("train", "s/f2f_ap") is None
    path.write_text("{")
    with pytest.raises(StudyError, match="not valid JSON"):
        Manifest(path)


def test_flow_inputs_do_not_depend_on_the_order_of_scene(tmp_path: Path) -> None:
    from legs_f2f.reproduce import Manifest

    man = Manifest(tmp_path / "manifest.json")
    for s in ("moving_banana", "carrot_handover"):
        man.set("collect", s, status="done", inputs="x", data_digest=f"d-{s}")
    got = [
        Pipeline(out=tmp_path, scenes=order, settings=TINY, progress=False)._stores()
        for order in (("moving_banana", "carrot_handover"), ("carrot_handover", "moving_banana"))
    ]
    assert (
        got[0]
        == got[1]
        == [
            ("carrot_handover", "d-carrot_handover"),
            ("moving_banana", "d-moving_banana"),
        ]
    )


def test_dagger_round_trains_again_on_relabelled_episodes(tiny_run, tmp_path: Path, capsys) -> None:
    """One DAgger round at tiny settings: the round-0 checkpoints drive, the expert labels,
    every checkpoint trains again on all the data, and the round-1 bundle is the one
    evaluated; a rerun skips all of it; round 0 stays as it was."""
    src, _, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(src, run)
    before = json.loads((run / "manifest.json").read_text())["stages"]
    st = replace(
        TINY,
        dagger_rounds=1,
        dagger_episodes=2,
        dagger_learners=("sync", "f2f"),
        sweep_scenes=(),
        modes=("sync",),
        ablations=(),
    )
    pipe = Pipeline(out=run, scenes=(SCENE,), settings=st, progress=False, page_dir=tmp_path)
    pipe.run(("train", "eval"))
    out = capsys.readouterr().out
    man = json.loads((run / "manifest.json").read_text())["stages"]
    for m in ("sync", "f2f"):
        it = man["dagger"][f"{SCENE}/r1/{m}"]
        assert it["status"] == "done" and it["episodes"] == 2
        assert (run / "dagger" / "r1" / "data" / f"{SCENE}_{m}.zarr").is_dir()
    # the learner of each store is the round-0 checkpoint of its mode
    assert f"{SCENE}/f2f_ap driving (f2f)" in out and f"{SCENE}/umi driving (sync)" in out
    for v in ("umi", "mf_umi", "vlash", "f2f_ap"):
        r0, r1 = man["train"][f"{SCENE}/{v}"], man["train"][f"{SCENE}/{v}@r1"]
        assert r0 == before["train"][f"{SCENE}/{v}"]  # round 0 untouched
        assert r1["status"] == "done" and r1["weights"] != r0["weights"]
        cfg = json.loads((run / "dagger" / "r1" / "policy" / SCENE / v / "config.json").read_text())
        assert len(cfg["data"]["stores"]) == 3  # the demonstrations and both relabelled stores
        assert man["open_loop"][f"{SCENE}/{v}@r1"]["metrics"]["weights"] == r1["weights"]
    # the evaluation runs the round-1 bundle
    assert man["eval"][f"{SCENE}/main"]["inputs"] != before["eval"][f"{SCENE}/main"]["inputs"]
    Pipeline(out=run, scenes=(SCENE,), settings=st, progress=False, page_dir=tmp_path).run(
        ("train", "eval")
    )
    out = capsys.readouterr().out
    assert "recording" not in out and "training" not in out and "episodes, modes" not in out
    assert out.count("[dagger]") == 2 and "done, skipped (same learner and settings)" in out


def test_dagger_settings_are_checked() -> None:
    with pytest.raises(StudyError, match="dagger_rounds"):
        StudySettings(dagger_rounds=-1)
    with pytest.raises(StudyError, match="dagger_episodes must be an int >= 2"):
        StudySettings(dagger_episodes=1)
    with pytest.raises(StudyError, match="dagger learner 'umi' unknown"):
        StudySettings(dagger_rounds=1, dagger_learners=("umi",))
    with pytest.raises(StudyError, match="overlap the evaluation's"):
        StudySettings(dagger_rounds=1, dagger_seed=9990)
    with pytest.raises(StudyError, match="leave out"):
        StudySettings(dagger_learners=("vlash",), variants=("umi",))
    with pytest.raises(StudyError, match="true or false"):
        StudySettings().with_overrides({"dagger_planned_close": "yes"})
    st = StudySettings(dagger_rounds=2, dagger_episodes=10)
    assert [st.dagger_seed_of(r, m) for r in (1, 2) for m in st.dagger_learners] == [
        20000, 20010, 20020, 20030, 20040, 20050
    ]  # fmt: skip


def test_goal_verdicts_do_not_call_a_tie_at_zero_a_win() -> None:
    from legs_f2f.results_page import _goals

    def row(mode: str, k: int, n: int = 20) -> dict:
        return {"mode": mode, "success_rate": k / n, "episodes": n, "failures": {},
                "mean_execution_time_s": None}  # fmt: skip

    def goals(rates: dict[str, int]) -> list[str]:
        study = {"scenes": ["hammer_handover"], "ablations": [], "eval_episodes": 20}
        res = [row(m, k) for m, k in rates.items()]
        data = {"study": study, "groups": {("hammer_handover", "main"): {"results": res}},
                "manifest": {"stages": {}}}  # fmt: skip
        return _goals(data)

    zero = goals({"f2f": 0, "sync": 0, "vlash": 0, "oracle": 0})
    assert "F2F-AP best learned mode: does not hold: no learned mode succeeds" in zero[0]
    assert any("oracle: holds only vacuously (neither succeeds)" in g for g in zero)
    tie = goals({"f2f": 5, "sync": 5, "oracle": 6})
    assert "best learned mode: holds (tied with sync)" in tie[0] and "intervals overlap" in tie[0]
    win = goals({"f2f": 18, "sync": 2, "oracle": 18})
    assert "best learned mode: holds (f2f" in win[0] and "intervals separate" in win[0]
    lose = goals({"f2f": 2, "sync": 5, "oracle": 9})
    assert "best learned mode: does not hold (f2f" in lose[0]
    assert any("oracle: does not hold" in g for g in lose)


def test_the_page_says_which_controller_qp_backend_the_cells_ran() -> None:
    from legs_f2f.results_page import _backends_said

    def data(*cells):
        return {"groups": {("s", "main"): {"results": list(cells), "unavailable": []}}}

    assert _backends_said(data({"robot": "gripper", "qp_backend": None})) == ""
    assert _backends_said(data({"robot": "ur5e", "qp_backend": "core"})) == (
        ", controller QP backend `core`"
    )
    mixed = _backends_said(data({"robot": "ur5e", "qp_backend": "core"}, {"robot": "go2_saber"}))
    assert "`core`, `placo`" in mixed and "differ" in mixed  # a record without it: PlaCo's
