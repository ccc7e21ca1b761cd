"""``python -m affnav_sb3.plots RUN_DIR [--reference results.json ...] --out PNG``.

Plots the val success rate (and SPL) of a training run against env steps, from its
``evaluations.npz``, with horizontal lines for reference agents evaluated on the same episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402

from affnav_sb3.atomic import save_figure


def learning_curve(
    run: Path, out: Path, references: dict[str, float] | None = None, title: str | None = None
) -> Path:
    """Write the val SR / SPL curve of ``run`` to ``out``.

    :param references: agent name -> val SR, drawn as dashed lines.
    """
    data = np.load(Path(run) / "evaluations.npz")
    fig, ax = plt.subplots(figsize=(6.4, 4))
    ax.plot(data["timesteps"], data["success_rate"] * 100, "o-", label="OMG (A2C) val SR")
    ax.plot(data["timesteps"], data["spl"] * 100, "s--", label="OMG (A2C) val SPL", alpha=0.7)
    for k, (name, sr) in enumerate(sorted((references or {}).items())):
        ax.axhline(sr * 100, ls=":", color=f"C{k + 2}", label=f"{name} val SR")
    ax.set_xlabel("env steps")
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"Val success vs env steps ({Path(run).name})")
    fig.tight_layout()
    save_figure(fig, out, dpi=130)
    plt.close(fig)
    return out


class UsageError(Exception):
    """A missing run, a bad reference file or an unwritable output; printed as one line."""


def check_run(run: Path) -> None:
    """:raises UsageError: unless ``run`` is a run folder with val evaluations to plot."""
    if not run.is_dir():
        raise UsageError(f"no run folder at {run}; give a folder that affnav_sb3.train wrote")
    path = run / "evaluations.npz"
    if not path.is_file():
        raise UsageError(f"{run} has no evaluations.npz (written at the run's first val eval)")
    try:
        with np.load(path) as data:
            missing = [k for k in ("timesteps", "success_rate", "spl") if k not in data]
    except (OSError, ValueError):
        raise UsageError(f"{path} is not a readable NumPy .npz file (corrupt?)") from None
    if missing:
        raise UsageError(f"{path} has no {', '.join(missing)}: not an affnav_sb3.train run")


def check_out(out: Path) -> None:
    """:raises UsageError: if ``out`` cannot be written as an image file."""
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give an image file such as curve.png")
    kinds = FigureCanvasBase.get_supported_filetypes()
    if out.suffix and out.suffix[1:].lower() not in kinds:
        raise UsageError(f"--out {out}: unknown image type; valid: {', '.join(sorted(kinds))}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot create its folder ({e})") from None
    if not os.access(out.parent, os.W_OK):
        raise UsageError(f"--out {out}: {out.parent} is not writable")


def read_reference(path: Path) -> tuple[str, float]:
    """``(agent, val SR)`` of an ``affnav_sb3.evaluate`` ``results.json``."""
    try:
        res = json.loads(path.read_text())
        return str(res["agent"]), float(res["summary"]["all"]["sr"])
    except (OSError, ValueError) as e:
        raise UsageError(f"--reference {path}: cannot read it ({e})") from None
    except (KeyError, TypeError):
        raise UsageError(
            f"--reference {path}: not a results.json of affnav_sb3.evaluate "
            "(needs agent and summary.all.sr)"
        ) from None


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Plot a run's val learning curve.")
    ap.add_argument("run", type=Path)
    ap.add_argument(
        "--reference",
        nargs="*",
        type=Path,
        default=[],
        help="results.json files of reference agents (from affnav_sb3.evaluate)",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        check_run(args.run)
        refs = {}
        for path in args.reference:
            agent, sr = read_reference(path)
            if agent in refs:  # one line per agent: a second would silently replace the first
                raise UsageError(f"--reference {path}: a second results.json of agent {agent!r}")
            refs[agent] = sr
        check_out(args.out)  # last: it creates the output's folder
        try:
            out = learning_curve(args.run, args.out, refs)
        except OSError as e:
            raise UsageError(f"--out {args.out}: cannot write it ({e})") from None
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
