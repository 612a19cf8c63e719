"""``python -m legs_f2f.sim carrot_handover`` with no other argument: the shipped F2F-AP bundle
on the Go2 + Saber at the paper's latency, with a video; ``--policy expert``; clear errors."""

from __future__ import annotations

import json

import imageio.v3 as iio
import pytest

from legs_f2f.sim.__main__ import SHIPPED_BUNDLES, main, shipped_bundle

CARROT = SHIPPED_BUNDLES / "carrot_handover"
needs_bundle = pytest.mark.skipif(
    shipped_bundle("carrot_handover") is None,
    reason=f"the shipped carrot_handover bundle is absent ({CARROT}/f2f_ap)",
)


@needs_bundle
def test_default_runs_the_shipped_f2f_ap_bundle(tmp_path, capsys):
    """One short episode (2 s of simulation): the summary names the policy, the mode and the
    latency, and the MP4 shows the third-person view beside the painted wrist view."""
    out = tmp_path / "carrot"
    assert main(["carrot_handover", "--timeout-s", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "running the shipped F2F-AP bundle" in printed
    assert "carrot_handover / go2_saber / f2f_ap (f2f, latency 0.125+0.2+0.05 s)" in printed
    s = json.loads((out / "summary.json").read_text())
    assert (s["scene"], s["robot"], s["policy"], s["mode"]) == (
        "carrot_handover",
        "go2_saber",
        "f2f_ap",
        "f2f",
    )
    assert s["latency_s"] == {"obs": 0.125, "inference": 0.2, "controller": 0.05}
    assert s["episodes"] == 1 and s["episodes_detail"][0]["seed"] == 0
    assert s["episodes_detail"][0]["failure"] == "timeout" or s["episodes_detail"][0]["success"]
    frames = iio.imread(out / "episode_0.mp4")
    assert frames.shape[0] >= 15  # >= 1.5 s at 10 Hz
    assert frames.shape[1] == 240 and frames.shape[2] > 320  # third person | wrist


@needs_bundle
def test_learned_policy_flags_are_checked(tmp_path, capsys):
    out = str(tmp_path / "x")
    assert main(["carrot_handover", "--mode", "warp", "--out", out]) == 2
    assert "unknown mode 'warp'; valid modes: sync" in capsys.readouterr().err
    assert main(["carrot_handover", "--latency", "0.1,0.2", "--out", out]) == 2
    assert "expected three comma-separated delays" in capsys.readouterr().err
    # f2f_ap predicts from t+4 steps; a zero latency asks from t+0
    assert main(["carrot_handover", "--latency", "0,0,0", "--out", out]) == 2
    assert "predicts actions from t+4 steps" in capsys.readouterr().err
    # a bundle without the mode's variant names it
    bundle = tmp_path / "only_umi"
    bundle.mkdir()
    (bundle / "umi").symlink_to((CARROT / "umi").resolve())
    assert main(["carrot_handover", "--policy", str(bundle), "--out", out]) == 2
    assert "has no 'f2f_ap' checkpoint (needed by mode 'f2f')" in capsys.readouterr().err
    # the floating gripper has no controller to serve
    assert (
        main(
            [
                "carrot_handover",
                "--robot",
                "gripper",
                "--controller",
                "tcp://127.0.0.1:1",
                "--out",
                out,
            ]
        )  # fmt: skip
        == 2
    )
    assert "the floating gripper has no controller to serve" in capsys.readouterr().err


def test_expert_keeps_todays_behaviour(tmp_path, capsys):
    """``--policy expert``: live at zero latency, its summary without mode or latency."""
    out = tmp_path / "carrot"
    rc = main(["carrot_handover", "--policy", "expert", "--timeout-s", "1", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["policy"] == "expert" and "mode" not in s and "latency_s" not in s
    assert (out / "episode_0.mp4").stat().st_size > 1000
    assert "carrot_handover / go2_saber / expert:" in capsys.readouterr().out


def test_bad_policy_and_expert_flags_are_clear_errors(tmp_path, capsys):
    out = str(tmp_path / "x")
    assert main(["carrot_handover", "--policy", str(tmp_path / "nope"), "--out", out]) == 2
    assert "no such directory; valid: 'expert' or a directory" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["carrot_handover", "--policy", str(empty), "--out", out]) == 2
    assert "holds no checkpoint" in capsys.readouterr().err
    assert main(["carrot_handover", "--policy", "expert", "--mode", "f2f", "--out", out]) == 2
    assert "--mode and --latency are for a learned policy" in capsys.readouterr().err
    assert main(["carrot_handover", "--timeout-s", "0.1", "--out", out]) == 2
    assert "--timeout-s must be in [0.5, 600] s" in capsys.readouterr().err


def test_scene_without_a_shipped_bundle_runs_the_expert(tmp_path, capsys):
    """The default is the expert where no bundle ships, and the command says so."""
    scene = "tape_measure_hold"
    if shipped_bundle(scene) is not None:
        pytest.skip(f"{scene} ships a bundle now; pick a scene without one")
    out = tmp_path / "tape"
    assert main([scene, "--robot", "gripper", "--timeout-s", "0.5", "--out", str(out)]) == 0
    assert "no shipped policy bundle" in capsys.readouterr().out
    assert json.loads((out / "summary.json").read_text())["policy"] == "expert"
