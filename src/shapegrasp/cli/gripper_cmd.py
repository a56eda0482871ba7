"""``shapegrasp grippers`` and ``shapegrasp gripper show``."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grippers", help="list the built-in grippers (building any not built yet)")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.set_defaults(func=cmd_list)

    g = sub.add_parser("gripper", help="inspect a gripper")
    gsub = g.add_subparsers(dest="gripper_command", metavar="ACTION", required=True)
    s = gsub.add_parser("show", help="draw each preshape's surfaces and TCP from three views")
    s.add_argument("name", help="built-in gripper name or a .yaml/.toml description file")
    s.add_argument("--png", required=True, help="output picture")
    s.set_defaults(func=cmd_show)


def cmd_list(args: argparse.Namespace) -> int:
    from shapegrasp.grippers.cache import read_summary
    from shapegrasp.grippers.description import builtin_available, builtin_names, load_description

    rows = []
    for name in builtin_names():
        missing = builtin_available(name)
        if missing is not None:
            # a built-in whose model lives in an optional package that is not installed
            desc = load_description(name)
            rows.append({"name": name, "available": False, "install": missing, "model": desc.model})
            continue
        # The summary of the cached build answers without torch or MuJoCo; a gripper not built yet
        # is built now (once, a few seconds).
        row = read_summary(load_description(name))
        if row is None:
            from shapegrasp.grippers.gripper import load_gripper

            row = load_gripper(name).summary()
        rows.append({"available": True, **{k: row[k] for k in ("name", "preshapes", "max_opening_m", "model")}})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            if not r["available"]:
                print(f"{r['name']:<10} not installed: {r['install']}")
                continue
            print(f"{r['name']:<10} {len(r['preshapes']):>2} preshapes  opening <= {r['max_opening_m'] * 100:.1f} cm  ({r['model']})")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from shapegrasp.grippers.gripper import load_gripper
    from shapegrasp.reports.plots import draw_gripper

    g = load_gripper(args.name)
    path = draw_gripper(g, args.png)
    for p in g.preshapes:
        print(f"{p.name:<10} G={len(p.points_G):>5} S={len(p.points_S):>4} TCP=({p.tcp[0]:+.3f}, {p.tcp[1]:+.3f}, {p.tcp[2]:+.3f}) m")
    for p in g.preshapes:
        if p.self_contacts:
            pairs = ", ".join(f"{c.body1}/{c.body2} {c.depth * 1000:.1f} mm" for c in p.self_contacts)
            print(f"{p.name:<10} self-collisions: {pairs}")
    if any(p.self_contacts for p in g.preshapes):
        print("(parts of the hand that overlap at a preshape; the simulator ignores contacts between them)")
    print(f"built in {g.build_seconds:.1f} s" + (" (cached)" if g.from_cache else ""))
    print(f"wrote {path}")
    return 0
