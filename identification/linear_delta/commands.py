"""``delta-calib import klipper printer.cfg --out DIR``: a printer's own data as a calibration project.

The printer's client command (docs/command_line.md, docs/printers.md): it reads the Klipper
configuration (:mod:`~identification.linear_delta.klipper_import`) and writes ``calibration.toml``
and the probe CSV into ``--out`` as one folder, checked against its input before any work.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register"]


def _cmd_import(args: argparse.Namespace) -> int:
    from identification.commands.command_files import claim_outputs
    from identification.errors import UsageError
    from identification.linear_delta.klipper_import import (
        PROJECT_FILE,
        PROJECT_FILES,
        klipper_project_files,
        read_klipper_config,
    )
    from identification.outputs.atomic_output import OutputError

    out = Path(args.out)
    outputs = claim_outputs([(args.config, "the Klipper configuration")], [])
    folder = outputs.claim_folder("--out", out, replaces=PROJECT_FILES, force=args.force)
    source = Path(args.config).resolve()
    if source.parent == folder and source.name in PROJECT_FILES:
        # not even --force: the project would replace the only copy of the printer's data
        raise OutputError(out, f"holds {args.config} (the Klipper configuration) under a name the project "
                          "writes; import into another folder", "--out")
    present = [name for name in PROJECT_FILES if (folder / name).exists()]
    if present and not args.force:
        raise UsageError(f"{out} already holds a project ({', '.join(present)}); give --force to replace it")
    delta = read_klipper_config(args.config)
    files = klipper_project_files(delta, args.factors)
    with outputs:
        outputs.add_folder(folder, files, keep_others=True, drop=PROJECT_FILES)
    print(f"wrote {out / PROJECT_FILE} ({args.factors} factors) and {out / PROJECT_FILES[1]} "
          f"({len(delta.probes)} probe points)")
    print(f"next: delta-calib calibrate {out / PROJECT_FILE} --export klipper --export-out FILE "
          f"--homed-height-mm {delta.homed_height_mm!r}")
    return 0


def register(sub) -> None:
    """Add ``import`` to the ``delta-calib`` parser's sub-commands."""
    from identification.linear_delta.klipper_import import KLIPPER_FACTOR_SETS

    p = sub.add_parser(
        "import", help="a printer's own configuration and saved probes as a calibration project",
        description="Read a Klipper printer.cfg as SAVE_CONFIG left it (the delta's geometry and "
        "DELTA_CALIBRATE's probe points) and write a calibration project that calibrate fits as it is.",
    )
    p.add_argument("firmware", choices=("klipper",), help="the firmware whose configuration is read")
    p.add_argument("config", help="the printer.cfg (never written)")
    p.add_argument("--out", required=True, metavar="DIR", help="the project folder to write (created if missing)")
    p.add_argument("--factors", type=int, choices=sorted(KLIPPER_FACTOR_SETS), default=6,
                   help="factors to identify: 6 Klipper's DELTA_CALIBRATE set (three endstops, the delta radius, "
                   "two tower angles), 7 with the rod length, 9 with the bed tilt (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace a project already in --out")
    p.set_defaults(run=_cmd_import)
