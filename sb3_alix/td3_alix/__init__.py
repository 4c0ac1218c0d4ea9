from sb3_alix.td3_alix.policies import CnnPolicy, TD3ALIXPolicy
from sb3_alix.td3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

__all__ = ["TD3ALIX", "TD3LIX", "CnnPolicy", "DrQV2", "DrQV2Adaptive", "TD3ALIXPolicy", "TD3NoAug"]
