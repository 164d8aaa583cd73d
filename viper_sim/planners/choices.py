"""The allowed values of the policy network's settings, defined once: ``PolicyNetConfig``, the training
config and ``viper-sim ship-policy --attention`` read them from here (this module imports nothing, so
the command line can offer them without loading torch)."""

from __future__ import annotations

from typing import Literal, get_args

# attention: gather O(N*25), dense O(N^2) reference, auto: policy_net.resolve_form
AttentionForm = Literal["gather", "dense", "auto"]
ATTENTION_FORMS: tuple[str, ...] = get_args(AttentionForm)
# agent_features: encoder (paper) or decoder (team-shared; policy_net's module docstring)
AgentFeatures = Literal["encoder", "decoder"]
