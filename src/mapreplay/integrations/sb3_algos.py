"""SB3's off-policy algorithms by name (``"td3"``, ``"sb3-td3"``): what the SB3 plug-in's buffers
module, its model helpers (:mod:`~mapreplay.integrations.sb3`) and its learner in the project's
loop (:mod:`~mapreplay.integrations.sb3_agent`) share. It imports no other module of the plug-in,
so none of them imports another in a circle; importing it without SB3 says how to install it."""

from __future__ import annotations

from mapreplay.integrations.errors import missing_extra

try:
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
except ImportError as exc:  # the sb3 extra is optional
    raise missing_extra("mapreplay.integrations.sb3", "Stable-Baselines3", "sb3", exc) from exc

__all__ = ["ALGOS", "algo_class"]

ALGOS = ("ddpg", "td3", "sac")


def algo_class(algo: str) -> tuple[str, type[OffPolicyAlgorithm]]:
    """``(name, class)`` of an SB3 algorithm: ``"td3"`` or ``"sb3-td3"`` is ``("td3", TD3)``."""
    from stable_baselines3 import DDPG, SAC, TD3

    classes: dict[str, type[OffPolicyAlgorithm]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}
    name = algo.lower().removeprefix("sb3-") if isinstance(algo, str) else ""
    if name not in classes:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)} (or sb3-...); got {algo!r}")
    return name, classes[name]
