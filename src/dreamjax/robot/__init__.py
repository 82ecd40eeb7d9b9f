"""The robot side: numpy-only inference of an exported policy (no JAX, Flax, Optax,
Orbax, evosax or PyBullet). ``Policy.load("policy.npz").act(frame)``."""

from dreamjax.robot.policy import FrameError, Policy, PolicyFileError

__all__ = ["Policy", "PolicyFileError", "FrameError"]
