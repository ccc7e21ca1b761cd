"""affnav_sb3: affordance navigation as a Stable-Baselines3 plug-in.

Importing the package registers the Gymnasium environments, so that ``gymnasium.make`` and
SubprocVecEnv workers (which re-import it) find them.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

# Every registered id; tests parametrise over this table.
ENV_IDS = {
    "AffNav/AffordanceNav-v0": {},
    "AffNav/AffordanceNav-128-v0": {"image_size": 128},
    "AffNav/AffordanceNavLive-v0": {"backend": "live"},
}

for _env_id, _kwargs in ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point="affnav_sb3.envs:AffordanceNavEnv", kwargs=_kwargs)
