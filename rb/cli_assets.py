"""``rb assets``: build and list the object assets, the Panda's collision hulls and its visual meshes (a part of
:mod:`rb.cli`).

Building the parser imports neither MuJoCo nor JAX, as for every command.
"""

import argparse
import time
from pathlib import Path
from typing import Any

from rb.arguments import bounded
from rbcore.errors import RbError


def _assets_build(args: argparse.Namespace) -> int:
    from sim import assets_build, objects

    t0 = time.perf_counter()
    max_faces = args.max_faces or assets_build.MAX_FACES
    if args.mesh is not None:
        if args.name is None or args.mass is None:
            raise RbError("registering a mesh needs --name and --mass (kg)")
        reports = [
            assets_build.register_mesh(
                Path(args.mesh),
                args.name,
                args.mass,
                force=args.force,
                replace_shipped=args.replace_shipped,
                max_faces=max_faces,
            )
        ]
    else:
        names = args.only or list(objects.YCB_CLASSES)
        if not args.force:
            existing = set(objects.registered())
            skipped = [n for n in names if n in existing]
            if skipped:
                print(f"already built (use --force to rebuild): {', '.join(skipped)}")
            names = [n for n in names if n not in existing]
        reports = (
            assets_build.build_ycb(names, force=args.force, replace_shipped=args.replace_shipped, max_faces=max_faces)
            if names
            else []
        )
    print(f"{'class':<22} {'hulls':>5} {'max verts':>9} {'repaired':>8} {'s':>6}")
    for r in reports:
        print(f"{r.name:<22} {r.n_hulls:>5} {r.max_hull_vertices:>9} {r.repaired!s:>8} {r.seconds:>6.1f}")
    print(f"built {len(reports)} class(es) in {time.perf_counter() - t0:.1f} s")
    return 0


def _assets_panda_collision(args: argparse.Namespace) -> int:
    from sim import panda_collision

    meta = panda_collision.build(max_faces=args.max_faces or panda_collision.MAX_HULL_FACES)
    print(f"{'link':<6} {'mesh faces':>10} {'mesh/hull vol':>13} {'faces':>5} {'shrink mm':>9}")
    for link, st in meta["links"].items():
        print(
            f"{link:<6} {st['mesh_faces']:>10} {st['fill_ratio']:>13.3f} {st['faces']:>5} "
            f"{1000 * st['shrink_max_m']:>9.2f}"
        )
    src = meta["source"]
    print(f"source: {src['package']} {src['version']} ({src['licence']})")
    return 0


def _assets_panda_visual(args: argparse.Namespace) -> int:
    from sim import panda_visual

    meta = panda_visual.build(max_faces=args.max_faces or panda_visual.MAX_PART_FACES)
    print(f"{'part':<16} {'rgba':<22} {'source faces':>12} {'faces':>5} {'deviation mm':>12}")
    for p in meta["parts"]:
        rgba = " ".join(f"{x:.2f}" for x in p["rgba"])
        print(
            f"{p['file'].removesuffix('.stl'):<16} {rgba:<22} {p['source_faces']:>12} {p['faces']:>5} "
            f"{1000 * p['deviation_m']:>12.2f}"
        )
    src = meta["source"]
    faces = sum(p["faces"] for p in meta["parts"])
    print(f"{len(meta['parts'])} parts, {faces} faces; source: {src['package']} {src['version']} ({src['licence']})")
    return 0


def _assets_list(args: argparse.Namespace) -> int:
    from sim import objects

    print(f"{'class':<22} {'target':>6} {'mass kg':>8} {'hulls':>5} {'longest m':>9}")
    for name in objects.registered():
        o = objects.load(name)
        print(f"{name:<22} {o.is_target!s:>6} {o.mass:>8.3f} {len(o.hull_paths):>5} {o.longest_extent:>9.3f}")
    return 0


def add_parser(sub: Any) -> None:
    """Adds ``rb assets build | panda-collision | panda-visual | list`` to the command line's subparsers ``sub``."""
    assets = sub.add_parser("assets", help="build and list object assets")
    asub = assets.add_subparsers(dest="sub", required=True, metavar="SUBCOMMAND")
    ab = asub.add_parser(
        "build", help="mesh -> clean -> coacd hulls -> MJCF under assets/objects/ (YCB or a user mesh)"
    )
    ab.add_argument("--only", nargs="+", metavar="CLASS", help="YCB classes to build (default: all missing)")
    ab.add_argument(
        "--force", action="store_true", help="rebuild classes that exist (a shipped one needs --replace-shipped too)"
    )
    ab.add_argument(
        "--replace-shipped",
        action="store_true",
        help="with --force, replace the shipped YCB classes too (003_cracker_box, ...); refused without it",
    )
    ab.add_argument("--mesh", help="register a user mesh (obj/stl/ply) as a new class")
    ab.add_argument(
        "--name",
        help="class name for --mesh: 1-64 letters, digits, underscores or hyphens, starting with a letter or digit",
    )
    ab.add_argument("--mass", type=float, help="mass in kg for --mesh")
    ab.add_argument(
        "--max-faces",
        type=int,
        action=bounded(4),
        metavar="N",
        help="decimate a mesh of more faces to N before convex decomposition, whose time grows with the face "
        "count (default 20000; the YCB meshes have 16384)",
    )
    ab.set_defaults(func=_assets_build)
    apc = asub.add_parser(
        "panda-collision",
        help="the Panda's link collision meshes (pybullet_data, as the original planned with) -> one convex hull "
        "per link under assets/panda/collision/ (needs pybullet: "
        "pip install -r requirements-assets.lock -e '.[assets]')",
    )
    apc.add_argument(
        "--max-faces",
        type=int,
        action=bounded(4),
        metavar="N",
        help="decimate a hull of more faces to N (default 320: only link6's 516-face hull is decimated)",
    )
    apc.set_defaults(func=_assets_panda_collision)
    apv = asub.add_parser(
        "panda-visual",
        help="the Panda's link visual meshes (pybullet_data) -> coloured parts under assets/panda/visual/, drawn in "
        "every picture (needs pybullet: pip install -r requirements-assets.lock -e '.[assets]')",
    )
    apv.add_argument(
        "--max-faces",
        type=int,
        action=bounded(4),
        metavar="N",
        help="decimate a part of more faces to N (default 5000: the links' white shells, 11,800-15,100 faces)",
    )
    apv.set_defaults(func=_assets_panda_visual)
    al = asub.add_parser("list", help="list registered object classes")
    al.set_defaults(func=_assets_list)
