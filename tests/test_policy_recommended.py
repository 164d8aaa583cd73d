"""``policy:recommended`` resolves to the policy named in policies/RECOMMENDED, wherever make_planner lives."""

from __future__ import annotations

import pytest
import torch

from viper_sim.errors import CheckpointError
from viper_sim.planners import make_planner
from viper_sim.planners.policy_planner import POLICIES_DIR, recommended_policy_dir, resolve_policy_path


def test_the_alias_loads_the_folder_named_in_policies_recommended():
    name = (POLICIES_DIR / "RECOMMENDED").read_text().strip()
    assert recommended_policy_dir() == POLICIES_DIR / name
    assert resolve_policy_path("recommended") == POLICIES_DIR / name / "policy.pt"
    alias, direct = make_planner("policy:recommended"), make_planner(f"policy:{POLICIES_DIR / name}")
    a, b = alias.policy.state_dict(), direct.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("content, message", [(None, "cannot read"), ("", "one policy folder name"),
                                              ("../elsewhere", "one policy folder name")])
def test_a_missing_or_bad_pointer_is_one_sentence(tmp_path, content, message):
    if content is not None:
        (tmp_path / "RECOMMENDED").write_text(content)
    with pytest.raises(CheckpointError, match=message):
        recommended_policy_dir(tmp_path)
