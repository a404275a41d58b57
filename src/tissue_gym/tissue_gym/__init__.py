"""The sheet world as Gymnasium environments (``env.SheetEnv``, one id per scenario,
``registration.ENV_IDS``), the project's planners as policies (``policies``), a learned
policy (``learned``, trained by ``train``) and the node that plans with any of them
(``policy_node``). docs/gym.md."""
from .registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "register_envs"]
