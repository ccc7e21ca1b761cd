"""``python -m affnav_sb3.plots RUN_DIR [--reference results.json ...] --out PNG``.

Plots the val success rate (and SPL) of a training run against env steps, from its
``evaluations.npz``, with horizontal lines for reference agents evaluated on the same episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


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
    refs = {}
    for path in args.reference:
        res = json.loads(path.read_text())
        refs[res["agent"]] = res["summary"]["all"]["sr"]
    print(f"wrote {learning_curve(args.run, args.out, refs)}")


if __name__ == "__main__":
    main()
