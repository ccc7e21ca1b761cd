"""The comparison's figures from the run JSON files: Fig. 5a/5b (val SR against training episodes
and env steps), ``outcomes.png`` and Fig. 6 (one test episode's trajectories)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affnav_sb3.atomic import save_figure
from affnav_sb3.metrics import END_FIELDS, MANIPULATIONS


def fig5_axis(results: dict[str, list[dict]]) -> tuple[str, str]:
    """Fig. 5's x axis: training episodes, as the paper's, when every run's curve counts them
    (runs made before the count have env steps only), else env steps."""
    curves = [r["curve"] for rs in results.values() for r in rs if "curve" in r]
    counted = curves and all(
        "episodes" in c and np.isfinite(np.asarray(c["episodes"], dtype=float)).all()
        for c in curves
    )
    return ("episodes", "training episodes") if counted else ("timesteps", "env steps")


def write_fig5(out: Path, results: dict[str, list[dict]]) -> list[Path]:
    """Fig. 5a (val SR, mean ± sd per method) and 5b (Ours per manipulation) against training
    episodes, the paper's axis (``fig5a.png``, ``fig5b.png``), and against env steps
    (``fig5a_steps.png``, ``fig5b_steps.png``); env steps only where a run does not count
    episodes (:func:`fig5_axis`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first, _ = fig5_axis(results)
    axes = [(first, "")] + ([("timesteps", "_steps")] if first == "episodes" else [])

    def band(ax, rs, key, label, axis):
        curves = [r["curve"] for r in rs if key in r.get("curve", {})]
        if not curves:
            return
        n = min(len(c["timesteps"]) for c in curves)
        # Seeds end their evaluations at the same steps, not after the same episodes: the
        # band is drawn at the seeds' mean episode count.
        x = np.mean([np.asarray(c[axis][:n], dtype=float) for c in curves], axis=0)
        y = np.array([c[key][:n] for c in curves]) * 100
        ax.plot(x, y.mean(0), label=label)
        if len(y) > 1:
            ax.fill_between(
                x, y.mean(0) - y.std(0, ddof=1), y.mean(0) + y.std(0, ddof=1), alpha=0.2
            )

    paths = []
    for axis, suffix in axes:
        xlabel = "training episodes" if axis == "episodes" else "env steps"
        fig, ax = plt.subplots(figsize=(6, 4))
        for m, rs in results.items():
            band(ax, rs, "success_rate", m, axis)
        ax.set(xlabel=xlabel, ylabel="val SR (%)", title="Fig. 5a: val success rate")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"fig5a{suffix}.png")
        save_figure(fig, paths[-1], dpi=120)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6, 4))
        for man in MANIPULATIONS:
            band(ax, results.get("Ours(ALL)", []), f"sr_{man.lower()}", man, axis)
        ax.set(xlabel=xlabel, ylabel="val SR (%)", title="Fig. 5b: Ours(ALL) per manipulation")
        if ax.lines:  # no Ours(ALL) run among the results: an empty figure, no legend
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"fig5b{suffix}.png")
        save_figure(fig, paths[-1], dpi=120)
        plt.close(fig)
    return paths


def write_outcomes(out: Path, results: dict[str, list[dict]]) -> Path | None:
    """``outcomes.png``: how each model's test episodes end, per manipulation (success, Done
    elsewhere, the step limit; :func:`affnav_sb3.failures.plot_outcomes`), pooled over seeds.

    :return: the figure, or None when no run recorded how its episodes ended (runs made before
        the env reported it).
    """
    from affnav_sb3.failures import plot_outcomes

    by_model = {
        m: [
            rec
            for r in rs
            for rec in r.get("test_sampled", [])
            if all(k in rec for k in END_FIELDS)
        ]
        for m, rs in results.items()
    }
    by_model = {m: recs for m, recs in by_model.items() if recs}
    return plot_outcomes(by_model, out / "outcomes.png") if by_model else None


def fig6_episode(dataset: Path) -> int | None:
    """The first 'heat bread' test episode in a kitchen whose stove has no pan or pot (the
    paper's Fig. 6); else the first 'heat bread' test episode; None if there is none."""
    import gymnasium as gym

    env = gym.make("AffNav/AffordanceNav-v0", dataset=dataset, split="test", detector="gt")
    env = env.unwrapped
    first = None
    for k, ep in enumerate(env.episodes):
        if ep["affordance"] != "heat bread":
            continue
        first = k if first is None else first
        types = {o["type"] for o in env.data.scenes[ep["scene"]]["objects"]}
        if "StoveBurner" in types and not types & {"Pan", "Pot"}:
            return k
    return first


def write_fig6(out: Path, dataset: Path, models: dict[str, Path | None], seed: int = 0) -> Path:
    """One top-down map per method of the same test episode: trajectory, start, target
    places, the heat tools and where the agent said Done."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from affnav_sb3.agents import make_agent
    from affnav_sb3.envs.topdown import topdown
    from affnav_sb3.evaluate import ModelAgent

    k = fig6_episode(dataset)
    path = out / "fig6.png"
    if k is None:
        return path
    fig, axes = plt.subplots(1, len(models), figsize=(3.2 * len(models), 3.6), squeeze=False)
    for ax, (name, zip_path) in zip(axes[0], models.items(), strict=True):
        agent = make_agent("random", seed) if zip_path is None else ModelAgent(zip_path, seed=seed)
        det = {"detector": "gt"} if zip_path is None else agent.detector
        env = gym.make("AffNav/AffordanceNav-v0", dataset=dataset, split="test", **det)
        if zip_path is not None:
            agent.bind(env)
        obs, info = env.reset(options={"episode_id": k})
        base = env.unwrapped
        start = base.grid.decode(base.state)[0]
        done, reward = False, 0.0
        while not done:
            obs, reward, term, trunc, info = env.step(agent.act(obs, env))
            done = term or trunc
        img = topdown(base)
        ax.imshow(img)
        h = img.shape[0]

        def px(pos, base=base, h=h):
            x, z = base.grid.positions[pos]
            return x * 24, h - z * 24

        sx, sy = px(start)
        ax.plot(sx, sy, "g^", ms=8, label="start")
        for o in base.scene["objects"]:
            if o["type"] in ("Microwave", "Toaster", "StoveBurner"):
                (x0, z0), (x1, z1) = o["aabb"][0][:2], o["aabb"][1][:2]
                ax.text((x0 + x1) * 12, h - (z0 + z1) * 12, o["type"][:5], fontsize=6, color="k")
        ex, ey = px(base.grid.decode(base.state)[0])
        said_done = info.get("path_length", 0) and base.path_length < base._limit
        ax.plot(ex, ey, "rx" if not info.get("is_success") else "r*", ms=9)
        ax.set_title(
            f"{name}\n{'success' if info.get('is_success') else 'failure'}"
            f"{'' if said_done else ' (out of steps)'}",
            fontsize=8,
        )
        ax.axis("off")
        env.close()
    fig.suptitle(f"Fig. 6: 'heat bread', test episode {k} (yellow: target places)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
