"""The floating-base plausibility verdict of a motion, as the studio shows it.

The reconstruct job, an import and each mend store the check (skills/plausibility.py) in the
motion's ``meta["plausibility"]``: a verdict (yes / doubtful / no / unknown), the reasons as
sentences, the failing frame ranges and hints. Scrub and Mark show it, the failing frames are
marked while scrubbing, and Train warns before a floating-base job is launched on a motion
marked "no".
"""

from __future__ import annotations

from typing import Any

from skills.plausibility import ranges_text

VERDICT_WORDS = {"yes": "yes", "doubtful": "doubtful", "no": "no", "unknown": "not checked"}


def plausibility_of(meta: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stored check, or None for a motion that never had one (an imported file)."""
    p = (meta or {}).get("plausibility")
    return p if isinstance(p, dict) and isinstance(p.get("verdict"), str) else None


def verdict_text(p: dict[str, Any] | None) -> str:
    """One markdown paragraph: the verdict, why, which frames fail, and the check's hints (a
    foot hovering just above the floor: Mark planted)."""
    if p is None:
        return ""
    word = VERDICT_WORDS.get(p["verdict"], p["verdict"])
    text = f"Trackable with a floating base: **{word}**"
    reasons = [str(r) for r in p.get("reasons") or []]
    if reasons:
        text += ", because " + "; ".join(reasons)
    ranges = failing_ranges(p)
    if ranges:
        text += f" (failing frames: {ranges_text(ranges)})"
    text += "."
    hints = [str(h) for h in p.get("hints") or []]
    if hints:
        text += " *Hint:* " + "; ".join(hints) + "."
    return text


def failing_ranges(p: dict[str, Any] | None) -> list[tuple[int, int]]:
    out = []
    for r in (p or {}).get("frames_failing") or []:
        if isinstance(r, (list, tuple)) and len(r) == 2:
            out.append((int(r[0]), int(r[1])))
    return out


def fails_at(p: dict[str, Any] | None, frame: int) -> bool:
    return any(a <= frame <= b for a, b in failing_ranges(p))


def floating_warning(config: dict[str, Any], skills: list[dict[str, Any]],
                     motions: dict[int, dict[str, Any]]) -> str | None:
    """Why launching ``config`` on these skills is likely wasted, or None: a floating-base
    job on a motion whose check said "no"."""
    if config.get("root", "floating") != "floating":
        return None
    bad = []
    for sk in skills:
        p = plausibility_of((motions.get(sk.get("motion_id")) or {}).get("meta"))
        if p is not None and p["verdict"] == "no":
            reasons = "; ".join(str(r) for r in p.get("reasons") or []) or "no reason given"
            bad.append(f"{sk['name']} (motion #{sk['motion_id']}: {reasons})")
    if not bad:
        return None
    return ("a floating base is unlikely to track " + ", ".join(bad)
            + ". Pin the pelvis (the upper-body preset), mend the motion, or launch again "
            "to train anyway")
