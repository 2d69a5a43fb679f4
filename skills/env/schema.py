"""The env's sensor blocks: one list of specifications from which the backend's MuJoCo
sensors, their column layout, the state fields read from them (names, shapes, views) and the
reset rows are all generated, so a new block (say an object's pose, or hand-object contacts)
is one entry here and the tables of its objects in ``TaskEnv``.

A block senses a list of objects (bodies, sites, or pairs for contacts, each side the block's
type or a typed ``(mjtObj, name)``) with the same channels each; its columns are object-major
(all channels of the first object, then the next). A block with no objects in a scene (the
object blocks of a scene without an object) has no columns and no fields.
Channel ``c`` of block ``b`` is the state field ``b_c`` ([N, count, width], or [N] for a
``scalar`` block); a quaternion channel also gives the rotation matrices ``b_rot``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import torch

from skills.env.math import quat_to_mat

_S = mujoco.mjtSensor
_O = mujoco.mjtObj


@dataclass(frozen=True)
class Channel:
    name: str
    sensor: int  # mujoco.mjtSensor
    width: int
    quat: bool = False


@dataclass(frozen=True)
class Block:
    """``objtype`` (and ``reftype`` for contact pairs) name the sensed MuJoCo objects; ``dim``
    the size symbol of their count in state shapes (B bodies, S sites)."""

    name: str
    objtype: int
    channels: tuple[Channel, ...]
    dim: str = ""
    reftype: int | None = None
    intprm: tuple[int, ...] = ()
    scalar: bool = False  # one object, one value: a field of shape [N]

    @property
    def width(self) -> int:
        return sum(c.width for c in self.channels)


FRAME = (Channel("pos", _S.mjSENS_FRAMEPOS, 3), Channel("quat", _S.mjSENS_FRAMEQUAT, 4, True),
         Channel("lin_vel", _S.mjSENS_FRAMELINVEL, 3))

FOUND = (Channel("found", _S.mjSENS_CONTACT, 1),)  # data "found": the number of contacts
BODY_FRAME = (*FRAME, Channel("ang_vel", _S.mjSENS_FRAMEANGVEL, 3))

BLOCKS: tuple[Block, ...] = (
    # tracked bodies: pose and velocities (BeyondMimic's body terms)
    Block("body", _O.mjOBJ_XBODY, BODY_FRAME, "B"),
    # interaction sites (a racket's sweet spot, a foot): the target terms' link
    Block("site", _O.mjOBJ_SITE, FRAME, "S"),
    # contacts of the robot (its root's subtree) with itself
    Block("self_contacts", _O.mjOBJ_XBODY, FOUND, reftype=_O.mjOBJ_XBODY, intprm=(1, 0, 1),
          scalar=True),
    # the free object (a ball, a box), if the scene has one: its pose and velocities
    Block("object", _O.mjOBJ_XBODY, BODY_FRAME, "O"),
    # contact counts of typed pairs ((objtype, name), (reftype, name)): hands, body and
    # floor against the object, body and feet against the floor (``CONTACT_PAIRS``)
    Block("contacts", _O.mjOBJ_XBODY, FOUND, "P", reftype=_O.mjOBJ_GEOM, intprm=(1, 0, 1)),
)
# the pairs of the "contacts" block, in order (TaskEnv names their MuJoCo objects)
CONTACT_PAIRS = ("left_hand_object", "right_hand_object", "robot_object", "object_floor",
                 "robot_floor", "left_foot_floor", "right_foot_floor")


@dataclass(frozen=True)
class BlockLayout:
    block: Block
    start: int  # column inside the env's sensor block
    count: int

    @property
    def size(self) -> int:
        return self.count * self.block.width


@dataclass(frozen=True)
class SensorLayout:
    """Where the blocks' columns are: ``start`` is the first column after the model's own
    sensors; block offsets are relative to it."""

    start: int
    blocks: tuple[BlockLayout, ...]

    @property
    def size(self) -> int:
        return sum(b.size for b in self.blocks)

    def count(self, name: str) -> int:
        """The block's number of objects (0: not in this scene)."""
        return next((b.count for b in self.blocks if b.block.name == name), 0)


START_SENSOR = "studio_sensors_start"


def add_sensors(spec: mujoco.MjSpec, objects: dict[str, list]) -> None:
    """Add every block's sensors to a scene spec; ``objects[block]`` lists its object names
    (name pairs for a block with a ``reftype``)."""
    first = True
    for block in BLOCKS:
        for obj in objects.get(block.name, ()):
            name, ref = (obj if block.reftype is not None else (obj, None))
            objtype, name = name if isinstance(name, tuple) else (block.objtype, name)
            for ch in block.channels:
                s = spec.add_sensor()
                s.type, s.objtype, s.objname = ch.sensor, objtype, name
                if ref is not None:
                    s.reftype, s.refname = ref if isinstance(ref, tuple) else (block.reftype,
                                                                                ref)
                if block.intprm:
                    s.intprm = list(block.intprm)
                if first:
                    s.name, first = START_SENSOR, False


def layout_of(model: mujoco.MjModel, objects: dict[str, list]) -> SensorLayout:
    start = int(model.sensor_adr[mujoco.mj_name2id(model, _O.mjOBJ_SENSOR, START_SENSOR)])
    blocks, col = [], 0
    for block in BLOCKS:
        if not objects.get(block.name):  # a block without objects has no fields
            continue
        lay = BlockLayout(block, col, len(objects[block.name]))
        blocks.append(lay)
        col += lay.size
    layout = SensorLayout(start, tuple(blocks))
    if model.nsensordata != start + layout.size:
        raise RuntimeError(f"sensor layout mismatch: {model.nsensordata} columns, "
                           f"{start} + {layout.size} expected")
    return layout


# each block as plain data that compiled code specialises on: (name, start column, count,
# scalar, channels ((name, width, quat), ...))
BlockSpec = tuple[tuple[str, int, int, bool, tuple[tuple[str, int, bool], ...]], ...]


def block_spec(layout: SensorLayout) -> BlockSpec:
    return tuple((lay.block.name, lay.start, lay.count, lay.block.scalar,
                  tuple((c.name, c.width, c.quat) for c in lay.block.channels))
                 for lay in layout.blocks)


def state_fields(layout: SensorLayout) -> list[tuple[str, tuple[int, ...]]]:
    """The float32 state fields the blocks give (``read_blocks``) and their per-env shapes."""
    out: list[tuple[str, tuple[int, ...]]] = []
    for name, _, count, scalar, channels in block_spec(layout):
        if scalar:
            out.append((name, ()))
            continue
        for ch, width, quat in channels:
            out.append((f"{name}_{ch}", (count, width)))
            if quat:
                out.append((f"{name}_rot", (count, 3, 3)))
    return out


def read_blocks(sens: torch.Tensor, blocks: BlockSpec) -> dict[str, torch.Tensor]:
    """The env's sensor block [N, size] as the blocks' state fields (views, and rotation
    matrices of the quaternion channels)."""
    n = sens.shape[0]
    out: dict[str, torch.Tensor] = {}
    for name, start, count, scalar, channels in blocks:
        width = sum(w for _, w, _ in channels)
        blk = sens[:, start:start + count * width]
        if scalar:
            out[name] = blk[:, 0]
            continue
        blk = blk.reshape(n, count, width)
        col = 0
        for ch, w, quat in channels:
            v = blk[..., col:col + w]
            out[f"{name}_{ch}"] = v
            if quat:
                out[f"{name}_rot"] = quat_to_mat(v)
            col += w
    return out
