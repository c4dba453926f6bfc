"""The BVH file format, as far as SwordBlock needs it before Blender's importer reads a file:
a check of its whole structure (so that a broken file gets one clear message instead of the
importer's traceback) and the facts that choose the import settings."""

import math
import os
from dataclasses import dataclass

from ..errors import SwordBlockError

MOCAP_EXTENSIONS = (".bvh", ".fbx", ".gltf", ".glb")   # what Import Mocap and ``export`` take, via Blender
_ROOT_POSITION = ("xposition", "yposition", "zposition")
_CHANNELS = set(_ROOT_POSITION) | {"xrotation", "yrotation", "zrotation"}


@dataclass(frozen=True)
class BvhHeader:
    """What SwordBlock needs from a BVH file before importing it: joint names, the rest
    skeleton's largest extent along an axis (file units), the frame count and frame time,
    the root's OFFSET and its first-frame position channels (None without them)."""

    joints: tuple
    extent: float
    frames: int
    frame_time: float
    root_offset: tuple = (0.0, 0.0, 0.0)
    root_start: object = None

    @property
    def root_relative(self):
        """True when the root's position channels are offsets from its OFFSET rather than
        positions (some converters, e.g. the CMU/iClone files: OFFSET 105 cm, positions near
        0); Blender's importer reads them as positions, so the rig lands below the floor."""
        if self.root_start is None:
            return False
        offset = math.dist(self.root_offset, (0.0, 0.0, 0.0))
        return offset > 0.1 * self.extent and \
            math.dist(self.root_start, self.root_offset) > 0.5 * offset

    @property
    def scale(self):
        """Import scale to metres, from the skeleton's size: up to 3 units it is in metres,
        up to 300 in centimetres (CMU, Bandai: about 170 and 140), above that millimetres."""
        if self.extent <= 3.0:
            return 1.0
        return 0.01 if self.extent <= 300.0 else 0.001


@dataclass
class _Hierarchy:
    joints: list
    points: list            # each joint's and end site's rest position (file units)
    channels: int           # values per frame line
    root_channels: list
    motion: int             # index of the MOTION token line


def read_bvh_header(path):
    """Check a BVH file's structure and read its header; SwordBlockError naming the file and
    the problem (not a BVH, unbalanced braces, a bad OFFSET/CHANNELS line, no MOTION, frame
    lines with the wrong number of values or values that are not numbers, unknown or
    repeated channels, lines out of the order Blender's importer reads them in)."""
    name = os.path.basename(path)
    tokens = _tokens(path, name)
    tree = _hierarchy(tokens, name)
    frames, frame_time, first = _motion(tokens[tree.motion + 1:], tree.channels, name)
    extent = max(max(p[a] for p in tree.points) - min(p[a] for p in tree.points)
                 for a in range(3))
    root_start = None
    if all(a in tree.root_channels for a in _ROOT_POSITION):
        root_start = tuple(first[tree.root_channels.index(a)] for a in _ROOT_POSITION)
    return BvhHeader(tuple(tree.joints), float(extent), frames, frame_time, tree.points[0],
                     root_start)


def _tokens(path, name):
    """The file's non-blank lines as (line index, words)."""
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            lines = f.read().splitlines()
    except UnicodeDecodeError:
        raise SwordBlockError(f"'{name}' is not a BVH file (not text)") from None
    except OSError as err:
        raise SwordBlockError(f"Cannot read '{name}': {err.strerror}") from None
    tokens = [(k, line.split()) for k, line in enumerate(lines) if line.strip()]
    if not tokens or tokens[0][1][0].upper() != "HIERARCHY":
        raise SwordBlockError(f"'{name}' is not a BVH file (it does not start with HIERARCHY)")
    return tokens


def _bad(name, lineno, what):
    return SwordBlockError(f"Malformed BVH '{name}', line {lineno + 1}: {what}")


def _numbers(words, count, name, lineno, what):
    """``count`` finite floats from ``words``, or SwordBlockError saying ``what`` needs."""
    try:
        values = [float(v) for v in words]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise _bad(name, lineno, f"{what} needs {count} finite numbers: "
                                 f"'{' '.join(words)[:40]}'")
    return values


def _hierarchy(tokens, name):
    """Walk the HIERARCHY section: joints, rest positions, channel counts, braces."""
    tree = _Hierarchy([], [], 0, [], -1)
    stack, pending, root_seen = [], None, False     # stack: each open joint's position
    expect = []         # the lines that must come next: Blender's importer reads them by position
    for n, (k, tok) in enumerate(tokens[1:], start=1):
        key = tok[0].upper()
        if expect:
            if key != expect[0]:
                raise _bad(name, k, f"expected {expect[0]} here, not '{' '.join(tok)[:40]}'")
            expect.pop(0)
        if key in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise _bad(name, k, f"{tok[0]} without a name")
            if (key == "JOINT") != bool(stack) or (key == "ROOT" and root_seen):
                raise _bad(name, k, "JOINT outside ROOT" if key == "JOINT"
                           else "a second ROOT inside or after the first")
            root_seen = True
            pending = " ".join(tok[1:])
            expect = ["{", "OFFSET", "CHANNELS"]
        elif key == "END":
            if len(tok) < 2 or tok[1].lower() != "site":
                raise _bad(name, k, "'End' without 'Site'")
            if not stack:
                raise _bad(name, k, "End Site outside a joint")
            pending = ""
            expect = ["{", "OFFSET"]
        elif key == "{":
            if pending is None:
                raise _bad(name, k, "'{' without ROOT, JOINT or End Site")
            if pending:
                tree.joints.append(pending)
            stack.append(None)
            pending = None
        elif key == "}":
            if not stack:
                raise _bad(name, k, "unbalanced '}'")
            stack.pop()
        elif key == "OFFSET":
            if not stack or stack[-1] is not None:
                raise _bad(name, k, "OFFSET outside a joint, or twice in one")
            offset = _numbers(tok[1:], 3, name, k, "OFFSET")
            base = stack[-2] if len(stack) > 1 else (0.0, 0.0, 0.0)
            stack[-1] = tuple(b + o for b, o in zip(base, offset))
            tree.points.append(stack[-1])
        elif key == "CHANNELS":
            try:
                count = int(tok[1])
            except (IndexError, ValueError):
                raise _bad(name, k, "CHANNELS needs a count") from None
            if len(tok) != count + 2:
                raise _bad(name, k, f"CHANNELS {count} lists {len(tok) - 2} channels")
            names = [c.lower() for c in tok[2:]]
            unknown = [c for c, low in zip(tok[2:], names) if low not in _CHANNELS]
            if unknown:
                raise _bad(name, k, f"unknown channel '{unknown[0]}' (BVH channels are "
                                    "X/Y/Z position and rotation)")
            if len(set(names)) != len(names):
                raise _bad(name, k, "a channel is listed twice")
            rotations = sum(low.endswith("rotation") for low in names)
            if rotations not in (0, 3):
                raise _bad(name, k, f"{rotations} rotation channels (a joint has all three "
                                    "or none)")
            if not tree.channels:
                tree.root_channels = [c.lower() for c in tok[2:]]
            tree.channels += count
        elif key == "MOTION":
            tree.motion = n
            break
        else:
            raise _bad(name, k, f"unexpected '{tok[0]}'")
    if stack:
        raise SwordBlockError(f"Malformed BVH '{name}': a joint is not closed with '}}'")
    if not tree.joints or not tree.points:
        raise SwordBlockError(f"Malformed BVH '{name}': no joints")
    if tree.motion < 0:
        raise SwordBlockError(f"Malformed BVH '{name}': no MOTION section")
    return tree


def _motion(rest, channels, name):
    """The MOTION section: ``(frames, frame time, first frame's values)``, every frame line
    checked."""
    header = [[w.lower() for w in tok] for _, tok in rest[:2]]
    if len(header) < 2 or len(header[0]) != 2 or header[0][0] != "frames:" \
            or header[1][:2] != ["frame", "time:"] or len(header[1]) != 3:
        raise SwordBlockError(
            f"Malformed BVH '{name}': MOTION needs 'Frames: N' and 'Frame Time: T'")
    try:
        frames, frame_time = int(header[0][1]), float(header[1][2])
    except ValueError:
        raise SwordBlockError(
            f"Malformed BVH '{name}': MOTION needs 'Frames: N' and 'Frame Time: T'") from None
    if not (frame_time > 0 and math.isfinite(frame_time)):
        raise SwordBlockError(f"Malformed BVH '{name}': frame time {frame_time:g}")
    data = rest[2:]
    if frames < 1 or len(data) < frames:
        raise SwordBlockError(
            f"Malformed BVH '{name}': it says {frames} frames but has {len(data)} frame lines")
    first = None
    for k, tok in data[:frames]:
        if len(tok) != channels:
            raise _bad(name, k, f"{len(tok)} values for {channels} channels")
        values = _numbers(tok, channels, name, k, "a frame line")
        first = values if first is None else first
    return frames, frame_time, first
