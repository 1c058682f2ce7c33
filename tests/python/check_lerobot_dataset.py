"""Loads an `h2r export lerobot` dataset with LeRobot's own `LeRobotDataset` (run with a Python
that has `lerobot`, hence PyTorch). Usage: check_lerobot_dataset.py OUT

Checks: the dataset's length, episodes and fps against info.json; every declared feature's
shape in a frame; a few frames' values against the parquet rows read by pyarrow; an action
chunk through `delta_timestamps` (padded past an episode's end); a batch through a PyTorch
DataLoader; and stats.json against LeRobot's `aggregate_stats` of the episodes' statistics.
Prints a JSON summary."""

import glob
import json
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from lerobot.datasets.compute_stats import aggregate_stats
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from check_lerobot import check


def main(out):
    info = json.load(open(os.path.join(out, "meta/info.json")))
    feats = info["features"]
    d = LeRobotDataset("h2r/export", root=out)
    check(len(d) == info["total_frames"], f"{len(d)} frames, info.json says {info['total_frames']}")
    check(d.num_episodes == info["total_episodes"], f"{d.num_episodes} episodes")
    check(abs(d.fps - info["fps"]) < 1e-9, f"fps {d.fps}")

    files = sorted(glob.glob(os.path.join(out, "data/chunk-*/file-*.parquet")))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    for i in sorted({0, len(d) // 2, len(d) - 1}):
        item = d[i]
        row = table.slice(i, 1).to_pylist()[0]
        for k, ft in feats.items():
            shape = ft["shape"]
            got = item[k]
            want_shape = [] if shape == [1] else shape
            check(list(got.shape) == want_shape, f"frame {i}: {k} shape {tuple(got.shape)}, declared {shape}")
            want = np.asarray(row[k], dtype=np.float64)
            check(np.array_equal(got.numpy().astype(np.float64), want), f"frame {i}: {k} values")
        check(item["task"] == "hand-over: take the object from the human hand", "task")

    # An action chunk of four steps, as chunking policies ask for it.
    dt = 1 / info["fps"]
    chunked = LeRobotDataset("h2r/export", root=out, delta_timestamps={"action": [k * dt for k in range(4)]})
    ep = d.meta.episodes[0]
    last = ep["dataset_to_index"] - 1
    item = chunked[last]
    check(tuple(item["action"].shape) == (4, 7), f"action chunk {tuple(item['action'].shape)}")
    check(item["action_is_pad"].tolist() == [False, True, True, True], f"padding {item['action_is_pad']}")
    first = chunked[ep["dataset_from_index"]]
    rows = table.slice(ep["dataset_from_index"], 4).column("action").to_pylist()
    check(np.array_equal(first["action"].numpy(), np.asarray(rows, dtype=np.float32)), "action chunk values")

    loader = torch.utils.data.DataLoader(d, batch_size=8, shuffle=True, num_workers=0)
    batch = next(iter(loader))
    for k, ft in feats.items():
        shape = [] if ft["shape"] == [1] else ft["shape"]
        check(list(batch[k].shape) == [8] + shape, f"batch {k} shape {tuple(batch[k].shape)}")

    # stats.json is LeRobot's aggregate of the episodes' statistics.
    # (LeRobotDataset drops the episodes' `stats/` columns as it loads them: read them here.)
    episodes = pa.concat_tables(
        [pq.read_table(f) for f in sorted(glob.glob(os.path.join(out, "meta/episodes/chunk-*/file-*.parquet")))]
    ).to_pylist()
    check(len(episodes) == d.num_episodes, "episodes table rows")
    per_episode = []
    for e in episodes:
        s = {}
        for k in feats:
            s[k] = {
                stat: np.asarray(e[f"stats/{k}/{stat}"])
                for stat in ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"]
            }
        # An episode that never saw the object has no cloud statistics to weigh.
        per_episode.append({k: v for k, v in s.items() if v["count"][0] > 0})
    agg = aggregate_stats(per_episode)
    stats = json.load(open(os.path.join(out, "meta/stats.json")))
    for k in feats:
        for stat, v in agg[k].items():
            check(np.allclose(np.asarray(stats[k][stat], dtype=np.float64), v, rtol=1e-9, atol=1e-9),
                  f"stats.json {k} {stat} against lerobot's aggregate_stats")
        check(all(q in d.meta.stats[k] for q in ["q01", "q99"]), f"{k}: LeRobot reads the quantiles")

    import lerobot
    print(json.dumps({
        "frames": len(d),
        "episodes": d.num_episodes,
        "lerobot": lerobot.__version__,
        "torch": torch.__version__,
        "checked_frames": 3,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
