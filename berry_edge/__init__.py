"""berry-edge: emulated on-device RL on an undervolted accelerator (BERRY, DAC 2023).

`import berry_edge` registers the Gymnasium env ENV_ID (`berry_edge.nav.env.UavNavEnv`)
without importing Gymnasium: Gymnasium imports numpy, and the `berry-edge` command must set
its BLAS thread count before numpy loads (berry_edge.cli). If Gymnasium is already imported
the env is registered at once, otherwise as soon as Gymnasium finishes importing.

`berry_edge.nav` (the worlds, the env and the flight chain) is an attribute of the package
from its first use, imported then: `import berry_edge` itself stays free of numpy.
"""

import sys

__version__ = "0.1.0"

ENV_ID = "berry_edge/UavNav-v0"
MAX_EPISODE_STEPS = 100
"""The registered TimeLimit: the bundled worlds' `mission.max_steps` (tests hold the two
equal). gym.make's `max_episode_steps` overrides it, above or below the world's limit."""
REGISTERED_KWARGS = {"depth_format": "uint8", "world_time_limit": False}
"""The registered env's defaults, which differ from UavNavEnv's own (the project's pipeline
constructs UavNavEnv directly and keeps float32 depth and the world's time limit): uint8
depth, the image convention of RL libraries, and the episode length left to gym.make's
TimeLimit alone. gym.make's keyword arguments override them."""


def _register_env() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="berry_edge.nav.env:UavNavEnv",
                           max_episode_steps=MAX_EPISODE_STEPS, kwargs=dict(REGISTERED_KWARGS))


class _RegisterAfterGymnasium:
    """A sys.meta_path finder: finds `gymnasium` through the other finders and has its loader
    register the env once the module has executed, then leaves sys.meta_path. A lookup
    without an import (importlib.util.find_spec) changes nothing. Not an importlib.abc
    subclass nor annotated: importing importlib.abc costs 30 ms and typing 10-20 ms."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        others = (f for f in sys.meta_path if f is not self and hasattr(f, "find_spec"))
        spec = next((s for s in (f.find_spec(name, path, target) for f in others) if s), None)
        if spec is not None and spec.loader is not None:
            execute = spec.loader.exec_module

            def exec_then_register(module):
                execute(module)
                if self in sys.meta_path:
                    sys.meta_path.remove(self)
                _register_env()

            spec.loader.exec_module = exec_then_register
        return spec


LAZY_SUBPACKAGES = ("nav",)
"""Subpackages `berry_edge.<name>` resolves on first attribute access (PEP 562)."""


def __getattr__(name: str) -> object:
    if name in LAZY_SUBPACKAGES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY_SUBPACKAGES))


if "gymnasium" in sys.modules:
    _register_env()
elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())
