"""How far two labelled datasets of the same units agree: e.g. pickable data settled by MuJoCo C and by MJX.

Both folders must hold the same kind of dataset. Units are matched by id (``units`` and ``unit_rows`` of each
shard: a unit's samples are contiguous in its shard; for shards written before ``unit_rows``, every unit of a
shard must hold the same number of rows); within a unit, samples are compared row by row. A row counts as the "same
input" when its candidate pose, grasp point and axis are equal in both (the grasps drawn for a unit can differ once
a label's random draws differ). Prints one JSON object: matched units and samples, positive rates, and the fraction
of rows with the same label, over all rows and over the same-input rows.

Usage: ``python benchmarks/compare_datasets.py DIR_A DIR_B [--json out.json]``
"""

import argparse
import json

import numpy as np

from rbcore.dataset import LABEL_FIELDS, SPLITS, load_npz, read_manifest, shard_paths


def load_units(root: str) -> dict[str, dict[str, np.ndarray]]:
    """unit id -> that unit's rows (every field but ``units``)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for split in SPLITS:
        for path in shard_paths(root, split):
            d = load_npz(path)
            ids = d.pop("units")
            counts = d.pop("unit_rows", None)
            n = len(d["pile_seed"])
            if counts is None:  # every unit of a shard holds the same number of rows
                if n % len(ids):
                    raise SystemExit(f"{path}: {n} rows do not split evenly over {len(ids)} units")
                counts = np.full(len(ids), n // len(ids))
            ends = np.cumsum(counts)
            for uid, a, b in zip(ids, ends - counts, ends, strict=True):
                out[str(uid)] = {k: v[a:b] for k, v in d.items()}
    return out


def compare(dir_a: str, dir_b: str) -> dict:
    kind = read_manifest(dir_a)["kind"]
    if read_manifest(dir_b)["kind"] != kind:
        raise SystemExit(f"{dir_a} and {dir_b} hold different kinds of dataset")
    a, b = load_units(dir_a), load_units(dir_b)
    keys = sorted(k for k in set(a) & set(b) if len(a[k]["pile_seed"]) == len(b[k]["pile_seed"]))
    if not keys:
        raise SystemExit("no unit of the same size is in both datasets")

    def rows(d, field):
        return np.concatenate([d[k][field] for k in keys])

    same_input = np.ones(len(rows(a, "pile_seed")), bool)
    for field in ("candidate_pose", "grasp_point", "grasp_axis", "init_pose"):
        same_input &= np.all(rows(a, field) == rows(b, field), axis=-1)
    labels = {}
    for name, (dtype, _) in LABEL_FIELDS[kind].items():
        if dtype != "bool":
            continue
        la, lb = rows(a, name), rows(b, name)
        labels[name] = {
            "positive_rate_a": round(float(la.mean()), 4),
            "positive_rate_b": round(float(lb.mean()), 4),
            "same_label": round(float(np.mean(la == lb)), 4),
            "same_label_same_input": round(float(np.mean(la[same_input] == lb[same_input])), 4),
        }
    return {
        "kind": kind,
        "a": dir_a,
        "b": dir_b,
        "units_a": len(a),
        "units_b": len(b),
        "matched_units": len(keys),
        "samples": int(same_input.size),
        "same_input_fraction": round(float(same_input.mean()), 4),
        "labels": labels,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir_a")
    ap.add_argument("dir_b")
    ap.add_argument("--json", default=None, help="also write the result to this file")
    args = ap.parse_args()
    result = compare(args.dir_a, args.dir_b)
    print(json.dumps(result, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
