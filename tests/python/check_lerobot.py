"""Reads an `h2r export lerobot` dataset with the reference readers and checks it against
the shards it came from. Usage: check_lerobot.py OUT ROWS.json H2R_BINARY DATA_DIR

ROWS.json: `h2r index query --format json` for the exported query. Checks: info.json's schema;
every data file read by pyarrow (types, totals, contiguous indices); the dataset loaded by
Hugging Face `datasets` the way LeRobotDataset loads it (features from info.json, Array2D for
the cloud); every frame of three episodes against the shard, decoded by the official MCAP
reader, with the episodes' statistics and quantiles against numpy and stats.json against
LeRobot's aggregate of them; a few steps' clouds against `h2r shard cloud`. Prints a JSON
summary. (`LeRobotDataset` itself: check_lerobot_dataset.py.)"""

import glob
import json
import os
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def fail(msg):
    print("FAILED: " + msg, file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def hf_features(info):
    """LeRobot's mapping from info.json's features to `datasets.Features`."""
    import datasets

    out = {}
    for key, ft in info["features"].items():
        shape = tuple(ft["shape"])
        if shape == (1,):
            out[key] = datasets.Value(dtype=ft["dtype"])
        elif len(shape) == 1:
            out[key] = datasets.Sequence(length=shape[0], feature=datasets.Value(dtype=ft["dtype"]))
        elif len(shape) == 2:
            out[key] = datasets.Array2D(shape=shape, dtype=ft["dtype"])
        else:
            fail(f"{key}: unexpected shape {shape}")
    return datasets.Features(out)


def shard_steps(path, seed):
    """Every /robot/state and /expert/action of one episode, decoded by the official reader."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    states, actions = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, m in reader.iter_decoded_messages(topics=["/robot/state", "/expert/action"]):
            if m.seed != seed:
                continue
            (states if channel.topic == "/robot/state" else actions)[m.step] = m
    return states, actions


def pose7(p):
    return [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]


def main(out, rows_path, h2r, data):
    rows = json.load(open(rows_path))
    info = json.load(open(os.path.join(out, "meta/info.json")))
    check(info["codebase_version"] == "v3.0", "codebase_version")
    check(info["robot_type"] == "franka_panda", "robot_type")
    check(abs(info["fps"] - 1 / 0.13) < 1e-9, f"fps {info['fps']}")
    check(info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", "data_path")
    feats = info["features"]
    for k in ["timestamp", "frame_index", "episode_index", "index", "task_index"]:
        check(k in feats, f"feature {k}")
    expect_shapes = {
        "observation.state": [9], "observation.ee_pose": [7], "observation.object_pose": [7],
        "observation.hand_pose": [7], "action": [7], "action.joint_targets": [9],
    }
    with_points = "observation.points" in feats
    if with_points:
        expect_shapes["observation.points"] = [1024, 3]
        expect_shapes["observation.point_labels"] = [1024]
        check(feats["observation.point_labels"]["dtype"] == "int8", "labels are int8")
    for k, s in expect_shapes.items():
        check(feats[k]["shape"] == s, f"{k} shape {feats[k]['shape']}")
        check(k == "observation.point_labels" or feats[k]["dtype"] == "float32", f"{k} dtype")
    check(info["total_episodes"] == len(rows), f"{info['total_episodes']} episodes, index says {len(rows)}")
    check(info["total_frames"] == sum(r["steps"] for r in rows), "total_frames against the index's steps")

    # The data files: pyarrow.
    files = sorted(glob.glob(os.path.join(out, "data/chunk-*/file-*.parquet")))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    check(table.num_rows == info["total_frames"], "rows")
    check(set(table.column_names) == set(feats), f"columns {table.column_names}")
    index = table.column("index").to_numpy()
    check((index == np.arange(table.num_rows)).all(), "index is 0..N")
    if with_points:
        t = table.schema.field("observation.points").type
        check(pa.types.is_fixed_size_list(t) and t.list_size == 1024 and t.value_type.list_size == 3, f"points type {t}")

    # The episodes table and the splits.
    episodes = pa.concat_tables(
        [pq.read_table(f) for f in sorted(glob.glob(os.path.join(out, "meta/episodes/chunk-*/file-*.parquet")))]
    ).to_pylist()
    check(len(episodes) == len(rows), "episode rows")
    ep_index = table.column("episode_index").to_numpy()
    for i, e in enumerate(episodes):
        check(e["episode_index"] == i, "episode_index order")
        check(e["dataset_to_index"] - e["dataset_from_index"] == e["length"], "length")
        check((ep_index[e["dataset_from_index"]:e["dataset_to_index"]] == i).all(), f"episode {i} frames")
        check(e["tasks"] == ["hand-over: take the object from the human hand"], "tasks")
        path = os.path.join(out, "data", f"chunk-{e['data/chunk_index']:03d}", f"file-{e['data/file_index']:03d}.parquet")
        check(os.path.exists(path), f"episode {i}'s data file {path}")
    for split, rng in info["splits"].items():
        a, b = map(int, rng.split(":"))
        check(all(e["split"] == split for e in episodes[a:b]), f"split {split}")
    tasks = pq.read_table(os.path.join(out, "meta/tasks.parquet")).to_pandas()
    check(tasks.index.name == "task" and int(tasks.loc["hand-over: take the object from the human hand"]["task_index"]) == 0, "tasks.parquet")
    stats = json.load(open(os.path.join(out, "meta/stats.json")))
    check(set(stats) == set(feats), "stats for every feature")
    if with_points:
        check(len(stats["observation.points"]["mean"]) == 3, "points stats reduce over points")
    quantile_keys = ["q01", "q10", "q50", "q90", "q99"]
    for name in feats:
        per_episode = sum(e[f"stats/{name}/count"][0] for e in episodes)
        check(per_episode == stats[name]["count"][0], f"{name}: episodes' counts add up to the dataset's")
        check(all(q in stats[name] for q in quantile_keys), f"{name}: quantiles in stats.json")
        # LeRobot's aggregate of the episodes' statistics (datasets/compute_stats.py).
        eps = [e for e in episodes if e[f"stats/{name}/count"][0] > 0]
        counts = np.array([e[f"stats/{name}/count"][0] for e in eps], dtype=np.float64)[:, None]
        col = lambda k: np.array([e[f"stats/{name}/{k}"] for e in eps], dtype=np.float64)
        total = counts.sum()
        mean = (col("mean") * counts).sum(axis=0) / total
        var = ((col("std") ** 2 + (col("mean") - mean) ** 2) * counts).sum(axis=0) / total
        want = {"min": col("min").min(axis=0), "max": col("max").max(axis=0), "mean": mean, "std": np.sqrt(var)}
        for q in quantile_keys:
            want[q] = (col(q) * counts).sum(axis=0) / total
        for k, v in want.items():
            check(np.allclose(stats[name][k], v, rtol=1e-9, atol=1e-9), f"{name}: stats.json {k} against the episodes' aggregate")

    # Hugging Face datasets, as LeRobotDataset loads the data files.
    import datasets

    ds = datasets.Dataset.from_parquet(files, features=hf_features(info)).with_format("numpy")
    check(len(ds) == info["total_frames"], "datasets rows")
    row = ds[len(ds) // 2]
    for k, s in expect_shapes.items():
        check(list(np.asarray(row[k]).shape) == s, f"datasets {k} shape {np.asarray(row[k]).shape}")

    # Every frame of three episodes against the shard, decoded by the official reader.
    by_key = {(r["campaign"], r["seed"]): r for r in rows}
    checked_frames = 0
    clouds = 0
    for e in episodes[:2] + episodes[-1:]:
        r = by_key[(e["campaign"], e["seed"])]
        check(e["outcome"] == r["status"] and e["scene_id"] == r["scene_id"], "episode metadata")
        if r["status"] == "success":
            check(abs(e["success_time_s"] - r["time_s"]) < 1e-12, "success time")
        shard = os.path.join(data, r["shard"])
        states, actions = shard_steps(shard, r["seed"])
        check(len(states) == e["length"], f"seed {r['seed']}: {len(states)} states, {e['length']} frames")
        frames = table.slice(e["dataset_from_index"], e["length"]).to_pylist()
        for k, fr in enumerate(frames):
            st, ac = states[k], actions[k]
            f32 = lambda v: np.asarray(v, dtype=np.float32)
            check((f32(fr["observation.state"]) == f32(st.joints)).all(), f"seed {r['seed']} step {k}: joints")
            check((f32(fr["observation.ee_pose"]) == f32(pose7(st.ee_pose))).all(), f"step {k}: ee pose")
            check((f32(fr["observation.object_pose"]) == f32(pose7(st.object_pose))).all(), f"step {k}: object pose")
            check((f32(fr["observation.hand_pose"]) == f32(pose7(st.hand_pose))).all(), f"step {k}: hand pose")
            check((f32(fr["action"][:6]) == f32(ac.ee_delta)).all(), f"step {k}: delta")
            check(fr["action"][6] == (1.0 if ac.close_gripper else 0.0), f"step {k}: gripper")
            check((f32(fr["action.joint_targets"]) == f32(ac.joint_targets)).all(), f"step {k}: targets")
            check(abs(fr["timestamp"] - np.float32(k * 0.13)) < 1e-6 and fr["frame_index"] == k, f"step {k}: time")
            checked_frames += 1
        # The episode's own statistics (LeRobot's `stats/FEATURE/STAT` columns) from its frames.
        st = np.asarray([f["observation.state"] for f in frames], dtype=np.float64)
        check(e["stats/observation.state/count"] == [e["length"]], f"seed {r['seed']}: stats count")
        check(e["stats/observation.state/min"] == list(st.min(axis=0)), f"seed {r['seed']}: stats min")
        check(e["stats/observation.state/max"] == list(st.max(axis=0)), f"seed {r['seed']}: stats max")
        check(np.allclose(e["stats/observation.state/mean"], st.mean(axis=0), rtol=0, atol=1e-9), "stats mean")
        check(np.allclose(e["stats/observation.state/std"], st.std(axis=0), rtol=0, atol=1e-6), "stats std")
        for q in quantile_keys:
            want = np.quantile(st, int(q[1:]) / 100, axis=0)
            check(np.allclose(e[f"stats/observation.state/{q}"], want, rtol=0, atol=1e-12), f"seed {r['seed']}: stats {q}")
        if with_points:
            pts = np.asarray([f["observation.points"] for f, lab in
                              ((f, f["observation.point_labels"]) for f in frames) if lab[0] != -1], dtype=np.float32)
            pts = pts.reshape(-1, 3).astype(np.float64)
            check(e["stats/observation.points/count"] == [len(pts)], f"seed {r['seed']}: points count")
            if len(pts):
                for q in quantile_keys:
                    want = np.quantile(pts, int(q[1:]) / 100, axis=0)
                    check(np.allclose(e[f"stats/observation.points/{q}"], want, rtol=0, atol=1e-9), f"seed {r['seed']}: points {q}")
        if with_points:
            for k in sorted({0, e["length"] // 2, e["length"] - 1}):
                c = json.loads(subprocess.check_output(
                    [h2r, "shard", "cloud", shard, "--seed", str(r["seed"]), "--step", str(k), "--format", "json"]))
                got = np.asarray(frames[k]["observation.points"], dtype=np.float32)
                labels = np.asarray(frames[k]["observation.point_labels"])
                if c["points"]:
                    check((got == np.asarray(c["points"], dtype=np.float32)).all(), f"seed {r['seed']} step {k}: points")
                    check((labels == np.asarray(c["labels"])).all(), f"step {k}: labels")
                else:
                    check((labels == -1).all() and (got == 0).all(), f"step {k}: an empty view")
                clouds += 1

    print(json.dumps({
        "frames": table.num_rows,
        "episodes": len(episodes),
        "data_files": len(files),
        "checked_frames": checked_frames,
        "checked_clouds": clouds,
        "datasets": datasets.__version__,
        "pyarrow": pa.__version__,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:5])
