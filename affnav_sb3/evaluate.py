"""``python -m affnav_sb3.evaluate``: run the fixed episodes and write results and tables.

python -m affnav_sb3.evaluate --agent oracle --split test --out results/oracle
python -m affnav_sb3.evaluate --agent logs/a2c/AffNav-AffordanceNav-v0_1/best_model.zip
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import gymnasium as gym
from tqdm import tqdm

import affnav_sb3  # noqa: F401  (registers the envs)
from affnav_sb3.agents import AGENTS, make_agent
from affnav_sb3.dataset.store import DatasetError, write_atomic
from affnav_sb3.envs.affordance_nav import detector_kwargs
from affnav_sb3.metrics import format_tables, record_from_info, summarize
from affnav_sb3.models import UsageError, dataset_identity
from affnav_sb3.resolve import relocate_detector
from affnav_sb3.rollout import EVAL_ENVS, model_predictor, run_fixed_episodes


class ModelAgent:
    """Any saved SB3 model, whatever the algorithm, with its custom extractor.

    It refuses a dataset whose graph, affordance list or observation space differs from the
    model's, and reads the offline frozen features of that dataset when the extractor has any.
    """

    def __init__(
        self,
        path: Path,
        device: str = "cpu",
        deterministic: bool = False,
        seed: int = 0,
        env=None,
        features: bool = True,
    ):
        import torch as th

        from affnav_sb3.models import load_model

        self.model = load_model(path, device=device)
        self.features = features
        if env is not None:
            self.bind(env)
        self.state = None
        self.deterministic = deterministic  # sampled by default, as SAVN's A3C evaluation
        th.manual_seed(seed)

    @property
    def detector(self) -> dict:
        """The env kwargs of the detector the model was trained with (models saved before the
        detector option read the ground truth)."""
        return dict((getattr(self.model, "affnav", None) or {}).get("detector", {"detector": "gt"}))

    def bind(self, env) -> None:
        """Check ``env``'s dataset against the model and attach its offline frozen features."""
        from affnav_sb3.models import check_dataset

        base = env.unwrapped
        check_dataset(self.model, base.data.root, env.observation_space)
        extractor = self.model.policy.features_extractor
        if self.features and hasattr(extractor, "frozen_networks"):
            from affnav_sb3.features import attach, model_table_dtype

            attach(extractor, base.data.root, base.size, dtype=model_table_dtype(self.model))

    def act(self, obs, env) -> int:
        action, self.state = self.model.predict(
            obs, state=self.state, deterministic=self.deterministic
        )
        return int(action)

    def reset(self):
        self.state = None


def run_episodes(
    agent,
    env,
    n: int,
    video: int = 0,
    out: Path | None = None,
    progress: bool = True,
    seed: int | None = None,
) -> list[dict]:
    """Run ``n`` fixed episodes in order, one env, and return their records.

    :param video: render the first N episodes as GIFs into ``out``.
    :param seed: seeds the env's first reset (its noisy detections), as
        :func:`~affnav_sb3.rollout.run_fixed_episodes` does, so that a run is repeatable.
    """
    records, frames = [], {k: [] for k in range(min(video, n))}
    for k in tqdm(range(n), desc="episodes", disable=not progress):
        obs, info = env.reset(seed=seed if k == 0 else None, options={"episode_id": k})
        if hasattr(agent, "reset"):
            agent.reset()
        done, shots = False, frames.get(k)
        while not done:
            if shots is not None:
                shots.append(env.render())
            obs, _, term, trunc, info = env.step(agent.act(obs, env))
            done = term or trunc
        if shots is not None:
            shots.append(env.render())  # where the agent said Done (or ran out of steps)
        records.append(record_from_info(info))
    if out is not None:
        write_gifs(frames, out)
    return records


def write_gifs(frames: dict[int, list], out: Path) -> None:
    """Write each episode's frames as ``out/episode_KKK.gif``.

    :param frames: rendered frames by episode position (none: nothing is written, and
        imageio, an optional extra, is not imported).
    """
    if not frames:
        return
    import imageio.v2 as imageio

    for k, shots in frames.items():
        # imageio's GIF writer reads duration in milliseconds; loop=0 loops forever.
        imageio.mimsave(out / f"episode_{k:03d}.gif", shots, duration=250, loop=0)


def add_identity(records: list[dict], episodes: list[dict]) -> None:
    """Give each record its episode's start state and floorplan, so that results can be paired
    by what the episode is (scene, affordance, start), not only by its id, and clustered by
    floorplan."""
    by_id = {ep["episode_id"]: ep for ep in episodes}
    for r in records:
        ep = by_id[r["episode_id"]]
        r["start"], r["floorplan"] = list(ep["start"]), ep["floorplan"]


def check_out(out: Path) -> None:
    """:raises UsageError: when ``out`` exists and is not a folder."""
    if out.exists() and not out.is_dir():
        raise UsageError(
            f"--out {out} is a file; give a folder for results.json, tables.md and the GIFs"
        )


def is_model_path(agent: str) -> bool:
    """Whether ``--agent`` names a saved model (a ``.zip``, or a file), not a named agent.

    :param agent: ``--agent``: a model path or a name of :func:`make_agent`.
    """
    path = Path(agent)
    return path.suffix == ".zip" or path.exists()


def evaluate(
    agent_name: str,
    split: str = "test",
    dataset=None,
    episodes: int | None = None,
    out: Path | None = None,
    video: int = 0,
    seed: int = 0,
    deterministic: bool = False,
    n_envs: int = EVAL_ENVS,
    detector: str | None = None,
) -> dict:
    """Run the first ``episodes`` fixed episodes of ``split`` (all by default).

    :param agent_name: a name of :data:`~affnav_sb3.agents.AGENTS` or a ``model.zip``.
    :param out: folder for ``results.json``, ``tables.md`` and the GIFs (None: write nothing).
    :param video: write the first N episodes as GIFs.
    :param n_envs: envs a model steps together, one batched forward per step (see
        :mod:`affnav_sb3.rollout`); sampled results are reproducible for a given seed and
        ``n_envs``.
    :param detector: ``--detector`` of the env (``auto``, ``gt``, ``noisy`` or a checkpoint);
        None: the one a model was trained with, and ``gt`` for the named agents, which read no
        detections.
    """
    if n_envs < 1:
        raise UsageError(f"n_envs must be >= 1, got {n_envs}")
    if dataset is None:
        from affnav_sb3.collect import default_dataset

        dataset = default_dataset()

    path = Path(agent_name)
    is_model = is_model_path(agent_name)
    agent = (
        ModelAgent(path, deterministic=deterministic, seed=seed)
        if is_model
        else make_agent(agent_name, seed)
    )
    if detector is not None:
        det = detector_kwargs(detector, dataset)
    else:
        det = agent.detector if is_model else {"detector": "gt"}
        if is_model:  # by its SHA-256 in this dataset, which may have moved since training
            sha = (getattr(agent.model, "affnav", None) or {}).get("detector_sha256")
            det = relocate_detector(det, Path(dataset), sha)

    # A model sees frames of the size it was trained on (AffordanceNav-128-v0's, for one).
    size = {"image_size": agent.model.observation_space["rgb"].shape[-1]} if is_model else {}

    def make() -> gym.Env:
        return gym.make(
            "AffNav/AffordanceNav-v0",
            dataset=dataset,
            split=split,
            render_mode="rgb_array" if video else None,
            **size,
            **det,
        )

    env = make()
    if is_model:
        agent.bind(env)
    n = (
        len(env.unwrapped.episodes)
        if episodes is None
        else min(episodes, len(env.unwrapped.episodes))
    )
    if out is not None:
        check_out(out)
        out.mkdir(parents=True, exist_ok=True)
    if isinstance(agent, ModelAgent):
        envs = [env] + [make() for _ in range(min(n_envs, n) - 1)]
        predict = model_predictor(agent.model, agent.deterministic)
        frames = {k: [] for k in range(min(video, n))}
        records = run_fixed_episodes(predict, envs, range(n), True, seed, frames)
        for e in envs[1:]:
            e.close()
        if out is not None:
            write_gifs(frames, out)
    else:
        records = run_episodes(agent, env, n, video, out, seed=seed)
    add_identity(records, env.unwrapped.episodes)
    summary = summarize(records)
    tables = format_tables({agent_name: summary})
    identity = dataset_identity(dataset)
    if out is not None:
        # The dataset's hash and the split: metrics pairs two results only when both agree.
        result = {"agent": agent_name, "split": split, "dataset": identity}
        result |= {"summary": summary, "episodes": records}
        write_atomic(out / "results.json", json.dumps(result, indent=1))
        write_atomic(out / "tables.md", tables + "\n")
    env.close()
    return {"summary": summary, "tables": tables, "records": records, "dataset": identity}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate an agent on the fixed episodes.")
    ap.add_argument("--agent", required=True, help=f"{'|'.join(AGENTS)} or PATH/TO/model.zip")
    ap.add_argument("--split", default="test", help="val or test")
    ap.add_argument("--dataset", help="dataset folder (default: the user cache's small one)")
    ap.add_argument("--episodes", type=int, help="first N episodes (default: all)")
    ap.add_argument("--out", type=Path, help="folder for results.json, tables.md and videos")
    ap.add_argument(
        "--video",
        type=int,
        default=0,
        help="write the first N episodes as GIFs (a model's results are the same as without)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--n-envs",
        type=int,
        help=f"envs a model steps together, one batched forward per step (default {EVAL_ENVS})",
    )
    ap.add_argument(
        "--deterministic",
        action="store_true",
        help="greedy actions for a model (default: sampled, seeded)",
    )
    ap.add_argument(
        "--detector",
        help="the env's detections: auto (DATASET/detector.pt), gt, noisy or a checkpoint "
        "(default: those the model was trained with)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.split not in ("val", "test"):
        sys.exit(f"error: unknown split {args.split!r}; valid: val, test")
    if args.video < 0 or (args.episodes is not None and args.episodes < 1):
        sys.exit("error: --video must be >= 0 and --episodes >= 1")
    if args.video and args.out is None:
        sys.exit("error: --video needs --out, the folder the GIFs are written to")
    model_only = [("--deterministic", args.deterministic), ("--n-envs", args.n_envs is not None)]
    if not is_model_path(args.agent) and any(on for _, on in model_only):
        flags = ", ".join(f for f, on in model_only if on)
        sys.exit(f"error: {flags}: only for a model (.zip); {args.agent!r} is a named agent")
    try:
        if args.out is not None:
            check_out(args.out)  # before any episode runs
        res = evaluate(
            args.agent,
            args.split,
            args.dataset,
            args.episodes,
            args.out,
            args.video,
            args.seed,
            args.deterministic,
            EVAL_ENVS if args.n_envs is None else args.n_envs,
            args.detector,
        )
    except (ValueError, DatasetError, FileNotFoundError, UsageError) as e:
        sys.exit(f"error: {e}")
    print(res["tables"])
    if args.out:
        print(f"wrote {args.out / 'results.json'} and {args.out / 'tables.md'}")


if __name__ == "__main__":
    main()
