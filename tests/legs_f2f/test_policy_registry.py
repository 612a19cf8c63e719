"""legs_f2f.policy_registry: --policy expert or DIR, with clear errors listing what is valid."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from legs_f2f.policy_registry import PolicySpecError, resolve_policy
from legs_f2f.runtime.planners import PrivilegedPlanner
from legs_f2f.runtime.policy_interface import Policy


def test_expert_resolves_to_the_mode_s_planner_variant() -> None:
    p = resolve_policy("expert", scene="moving_banana", mode="f2f", dt=0.1, chunk_len=8)
    assert isinstance(p, PrivilegedPlanner) and isinstance(p, Policy)
    assert p.variant == "extrapolated" and p.expert.config.horizon == 8
    assert resolve_policy("expert", scene="moving_banana", mode="sync").variant == "stale"


@pytest.mark.parametrize("spec", ["", "Expert", "oracle"])
def test_unknown_names_list_what_is_valid(spec: str) -> None:
    with pytest.raises(PolicySpecError, match="'expert' or a directory"):
        resolve_policy(spec, scene="moving_banana", mode="sync")


def test_a_missing_directory_is_named(tmp_path: Path) -> None:
    with pytest.raises(PolicySpecError, match="no such directory.*'expert' or a directory"):
        resolve_policy(str(tmp_path / "ckpt"), scene="moving_banana", mode="sync")


def test_a_file_is_not_a_bundle(tmp_path: Path) -> None:
    f = tmp_path / "model.safetensors"
    f.write_bytes(b"")
    with pytest.raises(PolicySpecError, match="is a file, not a directory"):
        resolve_policy(str(f), scene="moving_banana", mode="sync")


def test_a_directory_without_a_bundle_gives_a_clear_error(tmp_path: Path) -> None:
    """Without the learned-policy module the error says so; with it, the loader's
    BundleError comes through, naming the directory and what is valid."""
    have_loader = importlib.util.find_spec("legs_f2f.runtime.learned_policy") is not None
    with pytest.raises(PolicySpecError) as e:
        resolve_policy(str(tmp_path), scene="moving_banana", mode="sync")
    msg = str(e.value)
    assert str(tmp_path) in msg and "'expert'" in msg
    if not have_loader:
        assert "learned bundles are not available in this build" in msg
