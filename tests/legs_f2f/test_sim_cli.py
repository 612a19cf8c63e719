"""``python -m legs_f2f.sim``: summary.json as the issue shows it, videos, clear errors."""

from __future__ import annotations

import json

from legs_f2f.sim.__main__ import main


def test_runs_episodes_and_writes_summary(tmp_path, capsys):
    out = tmp_path / "carrot"
    rc = main(
        [
            "carrot_handover",
            "--robot",
            "gripper",
            "--policy",
            "expert",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert list(s) == [
        "scene",
        "robot",
        "policy",
        "episodes",
        "success_rate",
        "mean_execution_time_s",
        "episodes_detail",
    ]
    assert (s["scene"], s["robot"], s["policy"], s["episodes"]) == (
        "carrot_handover",
        "gripper",
        "expert",
        2,
    )
    assert [d["seed"] for d in s["episodes_detail"]] == [3, 4]
    for d in s["episodes_detail"]:
        assert list(d) == ["seed", "success", "execution_time_s", "failure"]
        assert (out / f"episode_{d['seed']}.mp4").stat().st_size > 1000
    assert s["success_rate"] == 1.0
    assert "success rate 1.00" in capsys.readouterr().out


def test_unknown_names_are_clear_errors(capsys):
    assert main(["nope"]) == 2
    assert "valid scenes: stand, carrot_handover" in capsys.readouterr().err
    assert main(["pullback_car", "--robot", "go2_saber"]) == 2
    assert "valid robots: ur5e, gripper" in capsys.readouterr().err
    assert main(["pullback_car", "--policy", "learned"]) == 2
    assert "unknown policy 'learned': no such directory; valid: 'expert' or a directory" in (
        capsys.readouterr().err
    )
    assert main(["pullback_car", "--episodes", "0"]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err
    assert main(["pullback_car", "--seed", "x"]) == 2
    assert "--seed: invalid int value" in capsys.readouterr().err
