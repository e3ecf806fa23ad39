"""setup_chess: put the named dark chess pieces back on their marked start squares (the low-contrast case).

A checkerboard (a light static box carrying the collision, plus the 32 dark squares as two visual-only
bodies: PyBullet's shape arrays hold at most 16 shapes) lies on one side of the table; dark pieces of three kinds (pawn: a low cylinder, rook: a "castle" of stacked boxes, king: a tall
box with a cross on top) stand off the board on the other side. The variation names a piece kind and a count
(1 or 2); that many start squares are marked with a thin coloured tile. For a count of 2 both pieces are of
the named kind, so either piece may go to either marked square (the multi-target case); one piece of another
kind is always also off the board, so the instruction matters. Success (RLBench-style): every marked square
holds a piece of the named kind standing upright inside it, and nothing is grasped.

Roles: the pieces are ``manipulated``; the board, its dark squares and the markers are the ``receiver``.
Sizes under RO-SIZE come from the board's own scale (read back from ``Obj.scale``), so squares, markers and
the success regions scale together; the expert reads every size from the scene. Pieces are light and have
a high torsional friction, so that a tall piece grasped at its middle does not pivot between the finger pads.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLORS, rgba
from tgm.sim.tasks.base import Task

KINDS = ("pawn", "rook", "king")
COUNTS = (1, 2)
SQUARE_HALF = 0.015            # 3 cm squares: a 24 cm board
BOARD_HALF_Z = 0.005
N_SQ = 8
PIECE_COLOR = "black"
PIECE_MASS = 0.02
PIECE_SPINNING_FRICTION = 1.0
LIGHT_SQUARES = ("white", "silver", "yellow", "orange", "cyan", "lime")
DARK_SQUARES = ("gray", "olive", "teal", "maroon", "green", "navy", "purple")
MARKER_COLORS = ("red", "lime", "azure", "magenta", "yellow", "cyan", "orange", "rose")


def _piece_parts(kind: str):
    """Box parts [(half_extents, offset)] of the box-built kinds, offsets from the body origin at its base
    centre plus half height (so the origin is the grasp centre); the pawn is a cylinder."""
    if kind == "rook":
        return [((0.012, 0.012, 0.015), (0, 0, -0.004)), ((0.0145, 0.0145, 0.005), (0, 0, 0.016))]
    if kind == "king":
        return [((0.012, 0.012, 0.021), (0, 0, 0.0)), ((0.003, 0.009, 0.003), (0, 0, 0.024)),
                ((0.003, 0.003, 0.008), (0, 0, 0.026))]
    raise ValueError(kind)


# height of the body origin above the surface it stands on (before scaling)
_BASE_OFFSET = {"pawn": 0.016, "rook": 0.019, "king": 0.021}


class SetupChess(Task):
    name = "setup_chess"
    n_variations = len(KINDS) * len(COUNTS)
    unsupported_factors: dict[str, str] = {}

    def _decode(self, variation: int) -> tuple[str, int]:
        return KINDS[variation % len(KINDS)], COUNTS[variation // len(KINDS)]

    def instructions(self, variation: int) -> list[str]:
        kind, n = self._decode(variation)
        if n == 1:
            return [f"put the {kind} back on its marked start square",
                    f"set up the chess board: move the {kind} to the marked square",
                    f"place the {kind} piece on the highlighted square of the board",
                    f"return the {kind} to its starting square on the chess board"]
        return [f"put the two {kind}s back on their marked start squares",
                f"set up the chess board: move both {kind}s to the marked squares",
                f"place the two {kind} pieces on the highlighted squares of the board",
                f"return both {kind}s to their starting squares on the chess board"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        self.kind, self.count = self._decode(variation)
        side = 1.0 if rng.random() < 0.5 else -1.0
        board_c = np.array([rng.uniform(0.07, 0.11), side * rng.uniform(0.12, 0.14)])
        self.board_yaw = float(rng.uniform(-0.25, 0.25))
        bq = pb.getQuaternionFromEuler([0, 0, self.board_yaw])
        light = COLORS[LIGHT_SQUARES[rng.integers(len(LIGHT_SQUARES))]]
        dark = COLORS[DARK_SQUARES[rng.integers(len(DARK_SQUARES))]]
        half_board = SQUARE_HALF * N_SQ
        self.board = world.add_box("board", (half_board, half_board, BOARD_HALF_Z), (*board_c, BOARD_HALF_Z),
                                   light, mass=0.0, orientation=bq, role="receiver")
        s = self.board.scale
        sq = SQUARE_HALF * s
        self.sq_half = sq
        # add_box does not lift static bodies when it scales them: the centre stays at BOARD_HALF_Z
        self.board_top = BOARD_HALF_Z + self.board.size[2]
        # the dark squares: visual-only bodies (the board box carries the collision); PyBullet's shape
        # arrays hold at most 16 shapes, so two bodies of 16 squares each
        parts = [((sq, sq, 0.0004), (self._sq_offset(i), self._sq_offset(j), 0.0))
                 for i in range(N_SQ) for j in range(N_SQ) if (i + j) % 2 == 0]
        for k in range(2):
            chunk = parts[16 * k: 16 * (k + 1)]
            vis = pb.createVisualShapeArray([pb.GEOM_BOX] * len(chunk), halfExtents=[p[0] for p in chunk],
                                            visualFramePositions=[p[1] for p in chunk],
                                            rgbaColors=[rgba(dark)] * len(chunk), physicsClientId=world.c)
            body = pb.createMultiBody(0, -1, vis, (*board_c, self.board_top + 0.0004), bq,
                                      physicsClientId=world.c)
            world.register(f"board_dark_squares_{k}", body, "multibody", (sq,), dark, role="receiver")
        # marked start squares: distinct, away from the board's rim, not adjacent to each other
        cells = [(i, j) for i in range(1, N_SQ - 1) for j in range(1, N_SQ - 1)]
        chosen = []
        for k in rng.permutation(len(cells)):
            c = cells[k]
            if all(max(abs(c[0] - o[0]), abs(c[1] - o[1])) >= 3 for o in chosen):
                chosen.append(c)
                if len(chosen) == self.count:
                    break
        marker_color = COLORS[MARKER_COLORS[rng.integers(len(MARKER_COLORS))]]
        self.markers = []
        for k, (i, j) in enumerate(chosen):
            xy = self._cell_xy(board_c, i, j)
            m = world.add_box(f"marker_{k}", (sq * 0.85, sq * 0.85, 0.0006), (*xy, self.board_top + 0.0014),
                              marker_color, mass=0.0, orientation=bq, role="receiver", scalable=False)
            self.markers.append(m.name)
        # pieces off the board: `count` of the named kind plus one of another kind
        others = [k for k in KINDS if k != self.kind]
        kinds = [self.kind] * self.count + [others[rng.integers(len(others))]]
        if self.count == 1:
            kinds.append([k for k in others if k != kinds[-1]][0])
        spots = self._piece_spots(rng, len(kinds), board_c, half_board * s, side)
        self.targets, self.pieces = [], []
        for k, (kind, p) in enumerate(zip(kinds, spots)):
            name = f"{kind}_{k}"
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            self._add_piece(world, name, kind, p, yaw)
            self.pieces.append(name)
            if kind == self.kind:
                self.targets.append(name)

    def _piece_spots(self, rng, n, board_c, half_board, side):
        """Off-board spots at least 9 cm from the board's rim (an open finger reaches 7 cm from the grasp
        centre) and 9.5 cm from each other."""
        c, s = np.cos(self.board_yaw), np.sin(self.board_yaw)
        out = []
        for _ in range(4000):
            p = np.array([rng.uniform(-0.08, 0.25), -side * rng.uniform(-0.02, 0.27)])
            d = p - board_c
            u, v = abs(c * d[0] + s * d[1]), abs(-s * d[0] + c * d[1])
            gap = np.hypot(max(u - half_board, 0.0), max(v - half_board, 0.0))
            if gap >= 0.09 and all(np.linalg.norm(p - q) >= 0.095 for q in out):
                out.append(p)
                if len(out) == n:
                    return out
        raise RuntimeError("could not place the chess pieces")

    def _sq_offset(self, i: int) -> float:
        return (2 * i - (N_SQ - 1)) * self.sq_half

    def _cell_xy(self, board_c, i: int, j: int) -> np.ndarray:
        c, s = np.cos(self.board_yaw), np.sin(self.board_yaw)
        u, v = self._sq_offset(i), self._sq_offset(j)
        return np.asarray(board_c) + np.array([c * u - s * v, s * u + c * v])

    def _add_piece(self, world, name, kind, xy, yaw):
        q = pb.getQuaternionFromEuler([0, 0, yaw])
        color = COLORS[PIECE_COLOR]
        if kind == "pawn":
            world.add_cylinder(name, 0.012, 0.016, (*xy, 0.016), color, mass=PIECE_MASS, orientation=q,
                               role="manipulated", friction=1.0)
        else:
            world.add_compound(name, _piece_parts(kind), (*xy, _BASE_OFFSET[kind]), color, mass=PIECE_MASS,
                               orientation=q, role="manipulated", friction=1.0)
            obj = world.objects[name]
            if obj.scale != 1.0:   # add_compound scales about the origin: lift the base back onto the table
                pb.resetBasePositionAndOrientation(obj.body, (*xy, _BASE_OFFSET[kind] * obj.scale), q,
                                                   physicsClientId=world.c)
        # torsional friction at the finger pads keeps a tall piece from pivoting about the closing axis
        # (PyBullet multiplies the two bodies' coefficients; the fingers have 0.003)
        pb.changeDynamics(world.objects[name].body, -1, spinningFriction=PIECE_SPINNING_FRICTION,
                          physicsClientId=world.c)

    def _base_offset(self, world, name) -> float:
        obj = world.objects[name]
        kind = name.rsplit("_", 1)[0]
        return _BASE_OFFSET[kind] * obj.scale

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        remaining = list(self.targets)
        for m in self.markers:
            mpos, _ = world.pose(m)
            remaining.sort(key=lambda n: np.linalg.norm(world.pose(n)[0][:2] - mpos[:2]))
            name = remaining.pop(0)
            pos, quat = world.pose(name)
            yaw = self.grasp_yaw(quat)
            off = self._base_offset(world, name)
            # grasp at the body origin (the middle of the piece's main body): a low grasp lets tall pieces tip
            grasp_z = max(pos[2], 0.014)
            yield self.act((pos[0], pos[1], grasp_z), yaw, open_=False)
            # the grasp frame sits (grasp_z - piece base) above the piece's base: keep it so on the board,
            # the base released just above the marker's top
            above_base = grasp_z - (pos[2] - off)
            yield self.act((mpos[0], mpos[1], self.board_top + 0.0012 + above_base + 0.003), yaw, open_=True)
        yield self.act((mpos[0], mpos[1], self.board_top + 0.12), 0.0, open_=True)

    # --- success -----------------------------------------------------------------------------------------
    def success(self, world):
        if world.grasped_objects():
            return False
        c, s = np.cos(self.board_yaw), np.sin(self.board_yaw)
        for m in self.markers:
            mpos, _ = world.pose(m)
            ok = False
            for n in self.targets:
                p, q = world.pose(n)
                d = p[:2] - mpos[:2]
                u, v = c * d[0] + s * d[1], -s * d[0] + c * d[1]
                roll, pitch, _ = pb.getEulerFromQuaternion(q)
                upright = abs(roll) < 0.3 and abs(pitch) < 0.3
                on_board = abs(p[2] - self._base_offset(world, n) - self.board_top) < 0.01
                if abs(u) < self.sq_half and abs(v) < self.sq_half and upright and on_board:
                    ok = True
                    break
            if not ok:
                return False
        return True
