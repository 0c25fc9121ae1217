"""What a collision report's contacts are, for the diagnosis scripts: the things hit (pile, target, table, shelf,
row, the robot itself, the held object against them), the pile classes and the robot parts involved."""

from __future__ import annotations

from collections import Counter

import numpy as np

SKIP_SELF = [False]  # set by the no_self_collision variant: robot-robot contacts are not counted


def side(name: str, pile_classes: list[str]) -> str:
    if name.startswith(("panda/", "gripper/")):
        return "robot"
    if name.startswith("held/"):
        return "held"
    if name.startswith("target/"):
        return "target"
    if name.startswith("static"):
        return "row"
    if name.startswith("shelf"):
        return "shelf"
    if name == "table":
        return "table"
    if name.startswith("pile"):
        head = name.split("/")[0][len("pile") :]
        return f"pile:{pile_classes[int(head)]}" if head.isdigit() else "pile"
    return name


def classify(report, pile_classes: list[str]) -> dict:
    """What a collision report's contacts are: the things hit (coarse), the pile classes and the robot parts."""
    what, parts, piles = set(), set(), set()
    for a, b in report.pairs:
        sa, sb = side(a, pile_classes), side(b, pile_classes)
        if sa == "robot" and sb == "robot":
            if SKIP_SELF[0]:
                continue
            what.add("self")
            parts.update((a, b))
            continue
        if sb == "robot" or (sb == "held" and sa != "robot"):
            (a, sa), (b, sb) = (b, sb), (a, sa)
        other = sb.split(":")[0]
        if sb.startswith("pile:"):
            piles.add(sb.split(":", 1)[1])
        if sa == "robot":
            parts.add(a.split("/")[0] + "/" + a.split("/")[1].split("_")[0])
            what.add(other)
        elif sa == "held":
            what.add(f"held~{other}")
    if report.out_of_limits:
        what.add("joint_limits")
    return {"what": sorted(what), "parts": sorted(parts), "piles": sorted(piles), "min_dist": report.min_distance}


PRIORITY = ("pile", "target", "table", "shelf", "row", "self", "held~pile", "held~table", "held~shelf", "held~row")


def dominant(reports: list[dict]) -> str:
    c = Counter(w for r in reports for w in r["what"])
    if not c:
        return "unknown"
    top = max(c.values())
    best = [w for w in c if c[w] == top]
    return min(best, key=lambda w: PRIORITY.index(w) if w in PRIORITY else len(PRIORITY))


def first_invalid(ctx, path: np.ndarray, first: int, last: int, margin: float, pile_classes: list[str]) -> dict:
    """The contacts at the first invalid sample of segments first..last-1 (as :func:`primitives._line_valid`)."""
    step = float(ctx.config.line_check_step)
    for i in range(first, last):
        t = ctx.checker.first_invalid_on_segment(path[i], path[i + 1], step, margin=margin)
        if t is not None:
            q = path[i] + t * (path[i + 1] - path[i])
            out = classify(ctx.checker.check(q, margin=margin), pile_classes)
            out["segment"] = i
            return out
    return {"what": ["none_found"], "parts": [], "piles": [], "min_dist": None, "segment": None}


def base_contacts(checker, pile_classes: list[str], margin: float | None = None) -> list[str]:
    """What touches the Panda's base capsules (link0, link1: on the z axis, so the same for every configuration)
    in the checker's current state: when anything does, every configuration is invalid."""
    from sim.robot import HOME_Q

    hit = set()
    for a, b in checker.check(HOME_Q, margin=margin).pairs:
        for x, y in ((a, b), (b, a)):
            if x.startswith(("panda/link0", "panda/link1")) and not y.startswith(("panda/", "gripper/")):
                hit.add(side(y, pile_classes))
    return sorted(hit)
