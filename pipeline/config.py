"""The Hydra config tree: where it lives, its option groups, and plain conversion.

``conf/`` sits at the project root. Shipped configs name their asset files with
the ``${asset:...}`` resolver (paths relative to the project root), so runs work
from any working directory; user files are given as absolute paths or relative
to the working directory.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError, MissingMandatoryValue, OmegaConfBaseException

from stages.errors import ConfigError

PROJECT_ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = PROJECT_ROOT / "conf"


def _asset(path: str) -> str:
    return str(PROJECT_ROOT / path)


if not OmegaConf.has_resolver("asset"):
    OmegaConf.register_new_resolver("asset", _asset)


def available_options(group: str) -> list[str]:
    """Names of the configs in ``conf/<group>/``."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def to_plain(cfg: DictConfig) -> dict[str, Any]:
    """The config without Hydra's own node, resolved, as plain dicts and lists.

    Raises:
        ConfigError: a mandatory value (``???``) is unset or an interpolation fails.
    """
    try:
        plain = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except MissingMandatoryValue as exc:
        key = getattr(exc, "full_key", None) or "a value"
        raise ConfigError(f"{key} is not set (???): set it on the command line, e.g. {key}=...") from None
    except InterpolationResolutionError as exc:
        raise ConfigError(f"config interpolation failed: {str(exc).splitlines()[0]}") from None
    except OmegaConfBaseException as exc:
        raise ConfigError(f"bad config: {str(exc).splitlines()[0]}") from None
    assert isinstance(plain, dict)
    plain.pop("hydra", None)
    return plain


def compose(overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Compose the config as ``python -m pipeline <overrides>`` would, as plain containers."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return to_plain(hydra_compose(config_name="config", overrides=list(overrides)))
