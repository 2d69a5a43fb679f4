"""Install the bundled example library (skills/examples) into an empty studio.

``studio serve`` calls ``install_examples`` on start: when no skill exists yet, the keyframed
forehand and kick and the two ball clips (a two-hand pickup, a bounce-and-catch: their motions
carry the ball's object channel and the hand-ball contact channel, their skills a ball) are
generated (MuJoCo kinematics, a few seconds) and stored as Motion rows plus Skill rows, so that
a new user can train and replay without uploading anything, and the studio can show the ball
and the contact strip, and suggest the window from contact.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.services.motions import add_motion
from app.services.skills import skill_out
from skills.examples import EXAMPLES
from storage import models
from storage.blobs import BlobStore


def install_examples(session: Session, blobs: BlobStore, force: bool = False
                     ) -> list[dict[str, Any]]:
    """Store the example motions and skills if the library is empty (or ``force``).

    Returns the skills created (REST representation); an example whose name is taken is
    skipped, so running it twice never duplicates anything.
    """
    count = session.execute(select(func.count()).select_from(models.Skill)).scalar_one()
    if count and not force:
        return []
    created = []
    for ex in EXAMPLES:
        taken = session.execute(select(models.Skill.id).where(models.Skill.name == ex.name))
        if taken.first() is not None:
            continue
        motion = ex.motion()
        row = add_motion(session, blobs, motion, name=ex.name)
        skill = ex.skill(motion, motion_id=row.id).to_dict()
        skill_row = models.Skill(
            name=skill["name"], robot=skill["robot"], motion_id=row.id,
            interaction=skill["interaction"], goal=skill["goal"], object=skill["object"],
            nominal=skill["nominal"], reward_scale=skill["reward_scale"])
        session.add(skill_row)
        session.flush()
        created.append(skill_out(skill_row))
    return created
