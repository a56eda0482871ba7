"""Cut the energy tests' sample out of a household-val datagen file: one view per category,
object clouds, CoMs, grasps and labels only (no rendered clouds), so that the shipped model's
test ranks real held-out grasps.

    python scripts/energy_test_sample.py runs/household_val.h5 tests/energy/data/household_val_sample.h5
"""

from __future__ import annotations

import argparse

import h5py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("out")
    ap.add_argument("--view", nargs="+", default=["yaw0_elev0"], help="which view of each object (the first usable of these)")
    args = ap.parse_args()
    seen = set()
    with h5py.File(args.source, "r") as src, h5py.File(args.out, "w") as dst:
        for k in ("format", "meta", "identity"):
            dst.attrs[k] = src.attrs[k]
        for og in sorted(src["views"]):
            category = og.split("__", 1)[1].rsplit("_", 1)[0]
            usable = [
                v
                for v in args.view
                if (g := src["views"][og].get(v)) is not None and g.attrs.get("complete") and 0 < g.attrs["n_success"] < g.attrs["n_grasps"]
            ]
            if category in seen or not usable:
                continue
            seen.add(category)
            g = src["views"][og][usable[0]]
            out = dst.require_group("views").require_group(og).create_group(usable[0])
            for name in ("object_points", "com"):
                out.create_dataset(name, data=g[name][()], compression="gzip" if g[name].ndim > 1 else None)
            for sub in ("grasps", "labels"):
                src.copy(g[sub], out, name=sub)
            for k, v in g.attrs.items():
                out.attrs[k] = v
    print(f"{args.out}: {len(seen)} views, one per category")


if __name__ == "__main__":
    main()
