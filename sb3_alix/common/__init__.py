"""What our off-policy agents share: the agent base (:mod:`~sb3_alix.common.off_policy`), the agent
recipes (:mod:`~sb3_alix.common.recipes`), the argument checks every constructor runs
(:mod:`~sb3_alix.common.arguments`) and the A-LIX log keys (:mod:`~sb3_alix.common.log_keys`)."""
