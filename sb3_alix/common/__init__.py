"""What our off-policy agents share: the agent base (:mod:`~sb3_alix.common.off_policy`), the policy
base (:mod:`~sb3_alix.common.policies`) and the A-LIX log keys (:mod:`~sb3_alix.common.log_keys`). The
message of a refused argument is :mod:`sb3_alix.checks`', the presets' recipes :mod:`sb3_alix.recipes`."""
