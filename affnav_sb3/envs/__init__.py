from affnav_sb3.envs.affordance_nav import AffordanceNavEnv

__all__ = ["AffordanceNavEnv"]
