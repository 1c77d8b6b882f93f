"""``python -m pipeline +object=<name> +hand=<name> [stages=[...]] [key=value ...]``.

Composes the Hydra config, runs the requested stages through the cache and
prints a summary. User errors print one line and exit with status 2, before
anything is written to the store; an execution the robot aborted exits with 3
(its record is stored).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pipeline.config import available_options, to_plain
from stages.errors import UserInputError

EXIT_USER_ERROR = 2
EXIT_EXECUTION_ABORTED = 3  # the execute stage stopped the robot on a fault (results are stored)
_GROUP_ARG = re.compile(r"^\+{0,2}(object|hand)=(.*)$")


def check_group_choices(argv: list[str]) -> None:
    """Reject unknown object/hand names (also in sweeps) with one line, before Hydra does at length."""
    for arg in argv:
        m = _GROUP_ARG.match(arg)
        if not m or "(" in m.group(2):  # leave Hydra's sweep functions (choice(...), ...) to Hydra
            continue
        group, values = m.group(1), m.group(2)
        options = available_options(group)
        for value in values.split(","):
            if value not in options:
                raise UserInputError(f"unknown {group} {value!r}: expected one of {options}")
        if not arg.startswith("+"):
            raise UserInputError(f"{arg!r}: {group} is not in the defaults list: write +{arg}")


def check_overrides(argv: list[str]) -> None:
    """Compose once with plain overrides so that a bad one gives a single line, not Hydra's report.

    Runs only when every argument is an override (no Hydra flags such as
    ``-m``, ``--cfg`` or ``--help``, which Hydra handles itself).
    """
    if any(arg.startswith("-") for arg in argv):
        return
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from pipeline.config import CONF_DIR

    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            compose(config_name="config", overrides=argv, return_hydra_config=True)
    except (HydraException, OmegaConfBaseException) as exc:
        lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
        if len(lines) > 2 and lines[1].endswith(":"):  # "Available options in 'hand':" and one option per line
            lines = [lines[0], f"{lines[1]} {', '.join(lines[2:])}"]
        raise UserInputError("; ".join(lines[:2]) or type(exc).__name__) from None


#: In a sweep, a job that stopped on bad input leaves its one-line reason here (the sweep summary lists it).
JOB_ERROR_FILE = "error.txt"


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def hydra_main(cfg: DictConfig) -> None:
    from hydra.types import RunMode

    from pipeline.runner import run_pipeline

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    try:
        # Progress bars redraw with carriage returns: on a pipe or a log file they pile up on one line.
        result = run_pipeline(to_plain(cfg), run_dir=run_dir, show_progress=sys.stderr.isatty())
    except UserInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        if hydra_cfg.mode == RunMode.MULTIRUN:
            # One job's bad input (e.g. a hand that cannot reach an object's functional part) must not stop
            # the other jobs: record it; the sweep summary lists it and the sweep exits non-zero.
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / JOB_ERROR_FILE).write_text(f"{exc}\n")
            return
        sys.exit(EXIT_USER_ERROR)
    execution = result.artifacts.get("execute")
    if execution is not None and execution.outcome == "aborted" and hydra_cfg.mode != RunMode.MULTIRUN:
        # The robot stopped on a fault (timeout, rejected command, lost link): scripts must notice.
        print(f"error: execution aborted: {execution.reason}", file=sys.stderr)
        sys.exit(EXIT_EXECUTION_ABORTED)


def main() -> None:
    try:
        check_group_choices(sys.argv[1:])
        check_overrides(sys.argv[1:])
    except UserInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)
    hydra_main()


if __name__ == "__main__":
    main()
