"""``python -m hardware.robot +hand=<name> [+object=<name>] [driver=sim] [key=value ...]``: the robot server.

Composes the server's config (``conf/hardware/robot.yaml``, with the link settings of
``conf/hardware/link.yaml`` under ``hardware``; ``+hand=``/``+object=`` and their
``hand.*``/``object.*`` overrides from the project's groups), builds the driver
(``driver=sim``: the MuJoCo twin of the hand holding the object) behind the safety
layer, starts the Zenoh router and serves until SIGINT or SIGTERM. Once it listens
it prints one line starting with ``robot server ready`` to stdout.

``--spec FILE`` reads the whole composed config from a JSON file instead (the
launcher of :mod:`hardware.launch` uses it). Bad input prints one ``error:`` line
and exits with status 2; a failure to start (e.g. the port is taken) exits 1.
"""

from __future__ import annotations

import json
import re
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stages.errors import ConfigError, UserInputError

EXIT_USER_ERROR = 2
EXIT_START_FAILED = 1
DRIVERS = ("sim",)
READY = "robot server ready"
USAGE = (
    "usage: python -m hardware.robot +hand=<name> [+object=<name>] [driver=sim] [key=value ...]\n"
    "       python -m hardware.robot --spec <config.json>\n"
    "Serves the robot link (hardware/README.md): config conf/hardware/robot.yaml and conf/hardware/link.yaml."
)
_PROJECT_GROUP = re.compile(r"^\+{0,2}(object|hand)([.=])")


def compose_robot(overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The server's config (``conf/hardware/robot.yaml``) with ``overrides``, as plain containers."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from pipeline.config import CONF_DIR, to_plain

    try:
        if GlobalHydra.instance().is_initialized():  # inside `python -m pipeline` (same config dir)
            return to_plain(compose(config_name="hardware/robot", overrides=list(overrides)))
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            return to_plain(compose(config_name="hardware/robot", overrides=list(overrides)))
    except (HydraException, OmegaConfBaseException) as exc:
        lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
        raise UserInputError("; ".join(lines[:2]) or type(exc).__name__) from None


def compose_config(argv: Sequence[str]) -> dict[str, Any]:
    """The composed config of a command line: hand and object from the project's groups, the rest from robot.yaml.

    Raises:
        UserInputError: unknown hand or object, or an override Hydra cannot apply.
    """
    from pipeline.__main__ import check_group_choices, check_overrides
    from pipeline.config import compose

    check_group_choices(list(argv))
    project = [a for a in argv if _PROJECT_GROUP.match(a)]
    rest = [a for a in argv if not _PROJECT_GROUP.match(a)]
    cfg = compose_robot(rest)
    if project:
        check_overrides(project)
        main = compose(project)
        for group in ("hand", "object"):
            if group in main:
                cfg[group] = main[group]
    return cfg


def build_server(cfg: dict[str, Any]) -> Any:
    """The :class:`hardware.server.RobotServer` of a composed config (not yet listening).

    Raises:
        UserInputError: a missing hand or object, an unknown driver, or a bad config value.
    """
    from hardware.acl_log import AclDenialCounter
    from hardware.link import LinkSettings
    from hardware.safety import SafetyLimits
    from hardware.server import RobotServer, ServerRates
    from hardware.twin import MujocoTwin, TwinSettings
    from stages.hand_model import HandModel
    from stages.object_model import load_object
    from stages.reach import resolve_functional_finger

    driver_name = cfg.get("driver")
    if driver_name not in DRIVERS:
        raise ConfigError(f"driver = {driver_name!r}: expected one of {list(DRIVERS)}")
    if not cfg.get("hand"):
        raise ConfigError("no hand: give +hand=<name> (conf/hand/)")
    if not cfg.get("object"):
        raise ConfigError("driver=sim simulates the hand holding a tool: give +object=<name> (conf/object/)")
    link = LinkSettings.from_config(cfg["hardware"])
    rates = ServerRates.from_config(cfg["rates"])
    twin_settings = TwinSettings.from_config(cfg["twin"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    limits = SafetyLimits.from_config(
        cfg["safety"], tuple(hand.joint_names), hand.q_lower.cpu().numpy(), hand.q_upper.cpu().numpy()
    )
    obj = load_object(cfg["object"])
    finger = resolve_functional_finger(hand, obj, cfg.get("functional_finger"))
    from hardware.link import router_config

    router_config(link)  # credentials checked before the slow twin build and before anything listens
    driver = MujocoTwin(hand, obj, finger, twin_settings)
    describe = {"hand": hand.name, "object": obj.name, "object_hash": obj.content_hash(), "finger": finger}
    return RobotServer(link, limits, driver, rates, AclDenialCounter(), describe)


def serve(cfg: dict[str, Any]) -> None:
    """Build the server of ``cfg``, listen, print the ready line and serve until SIGINT/SIGTERM."""
    server = build_server(cfg)
    assert server.acl is not None
    server.acl.install()  # before Zenoh starts: it must see the router's access-control log
    try:
        server.open()
    except Exception as exc:  # zenoh.ZError: the endpoint cannot be bound, for one
        print(f"error: cannot start the robot server on {server.link.endpoint}: {exc}".splitlines()[0], file=sys.stderr)
        sys.exit(EXIT_START_FAILED)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    d = server.describe
    print(
        f"{READY}: {server.link.endpoint} prefix {server.link.prefix} driver {server.driver.name} "
        f"hand {d['hand']} object {d['object']} finger {d['finger']}",
        flush=True,
    )
    try:
        server.run()
    finally:
        server.close()


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(USAGE)
        return
    try:
        if args and args[0] == "--spec":
            if len(args) != 2:
                raise UserInputError("--spec takes one JSON file and nothing else")
            try:
                cfg = json.loads(Path(args[1]).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise UserInputError(f"--spec {args[1]!r}: cannot read a JSON config: {exc}") from None
        else:
            bad = [a for a in args if a.startswith("-")]
            if bad:
                raise UserInputError(f"unknown option {bad[0]!r}: expected overrides key=value (or --spec FILE)")
            cfg = compose_config(args)
        serve(cfg)
    except UserInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":
    main()
