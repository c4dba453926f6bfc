"""The live drive: the character driven by a model from the attacker sword.

``LiveDrive`` is the one stepping class (tests drive it headless; playback, the interactive
preview and the bake wrap it): it reads the scene's roles and start pose, checks that the
model fits, detaches the character's own actions while it drives (keyed channels would
overwrite the written pose) and puts everything back in ``restore``. It steps the model
file's own graph (core/model/file.Model, one onnxruntime thread), so a step depends only on
the pose and the attacker sword: the interactive drive, playback and the bake agree.
With ``contact`` (the scene's Blade contact setting by default) the keyed attacker track
meets the character's blade with core/runtime/contact's response (playback and the bake);
the interactive drive takes the attacker sword where the user puts it.
"""

import hashlib
import os

import bpy
import numpy as np
from mathutils import Matrix

from ...core import console
from ...core.errors import SwordBlockError
from ...core.generate import sparring
from ...core.model.file import Model, bundled_model_path
from ...core.motion import canonical, features
from ...core.motion.skeleton import (
    interpolate_matrices,
    normalized,
    orthonormal_frame,
    turn_between,
    turn_within,
    two_bone,
)
from ...core.motion.take import MIN_FRAMES
from ...core.runtime.contact import Contact
from ...core.runtime.controller import Controller, world_swords
from ..scene import mapped
from ..scene.animation import TRANSFORM_CHANNELS, assigned_channelbag
from ..scene.pose import PoseWriter
from ..scene.take import read_take, read_track, sample_frames, sword_reader
from ..setup.roles import read_roles

REACH = 0.97    # a hand target farther than this share of the arm's length shrugs the shoulder
BLEND_STEPS = 12    # model steps (0.4 s at 30 fps) at least from a rig's own pose to the guard


def _matrix(m):
    return np.array(m, dtype=np.float64)


def _channelbag_keys(id_data, bones=None):
    """Bytes of every key of ``id_data``'s assigned action slot (for change detection);
    with ``bones``, of its pose-bone channels only those of these bones."""
    bag = assigned_channelbag(id_data)
    if bag is None:
        return b""
    prefixes = None if bones is None else tuple(
        f'pose.bones["{bpy.utils.escape_identifier(b)}"]' for b in bones)
    out = []
    for fc in bag.fcurves:
        path = fc.data_path
        if prefixes is not None and path.startswith("pose.bones[") \
                and not path.startswith(prefixes):
            continue
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out.append(f"{path}[{fc.array_index}]{fc.mute}".encode())
        out.append(co.tobytes())
    return b"".join(out)


class _Saved:
    """What a drive changes on an object, to put back exactly: its transform channels and
    its pose bones' (an armature), its active action and slot."""

    def __init__(self, obj):
        self.obj = obj
        self.channels = {name: tuple(getattr(obj, name)) for name in TRANSFORM_CHANNELS}
        anim = obj.animation_data
        self.action = anim.action if anim else None
        self.slot = anim.action_slot if anim and anim.action else None
        self.bones = {}
        if obj.type == 'ARMATURE':
            for name, size in TRANSFORM_CHANNELS.items():
                values = np.empty(len(obj.pose.bones) * size, dtype=np.float32)
                obj.pose.bones.foreach_get(name, values)
                self.bones[name] = values

    def detach(self):
        """Unassign the active action (keys would overwrite the driven transform)."""
        if self.action is not None:
            self.obj.animation_data.action = None

    def restore(self):
        if self.action is not None:
            anim = self.obj.animation_data_create()
            anim.action = self.action
            if self.slot is not None:
                anim.action_slot = self.slot
        for name, values in self.bones.items():
            self.obj.pose.bones.foreach_set(name, values)
        for name, values in self.channels.items():
            setattr(self.obj, name, values)
        self.obj.update_tag()


def _hand_subtree(arm, hand, feature):
    """Bones that move rigidly with the hand: the hand and the bones whose nearest feature
    ancestor is the hand."""
    out = set()
    for bone in arm.data.bones:
        b = bone
        while b is not None and b.name not in feature:
            b = b.parent
        if b is not None and b.name == hand:
            out.add(bone.name)
    return out


class LiveDrive:
    """Drives the scene's character from its attacker sword with ``model``.

    ``frame_start``/``frame_end``: the simulated range (default the scene's); frame_start is
    the frame whose pose the drive starts from (a character retargeted onto the canonical
    skeleton steps from the guard, stood where it stands then, and is shown blending into
    it from its own pose over ``blend_steps``). The scene is sampled at its Model fps
    setting. Raises SwordBlockError, before changing anything, when the roles are
    incomplete or the model does not fit the character (joints, parents, roles, fps, layout
    version). ``contact``: the blades' contact response on the attacker's track (default:
    the scene's setting); ``response`` then holds the path stepped with.
    """

    def __init__(self, scene, model, *, frame_start=None, frame_end=None, contact=None,
                 report=console.report):
        self.scene, self.report = scene, report
        self.contact = bool(scene.swordblock.contact if contact is None else contact)
        self.attacker_moved = False     # show_attacker moved it off its keys
        self.roles = roles = read_roles(scene)
        fps = roles.fps                 # the scene's model rate: a model at another is refused
        start = scene.frame_start if frame_start is None else int(frame_start)
        end = scene.frame_end if frame_end is None else int(frame_end)
        scene_fps = scene.render.fps / scene.render.fps_base
        self.step_frames = scene_fps / fps
        # the start state from the fewest frames a take has; the attacker over the range
        self.arm = scene.objects[roles.armature]
        self.retarget = None
        self._read = read = roles if self._own_rig(model) else self._mapped_roles(model)
        take = read_take(scene, read, frame_start=start, frame_end=start + int(
            np.ceil((MIN_FRAMES - 1) * self.step_frames)), fps=fps, report=report)
        if read is not roles:
            self._build_retarget(take)
            take = self.retarget.take_in(take)
        model.fits(features.Layout.for_take(take))
        self.model = model
        self.frame_start, self.frame_end = start, end
        frames = sample_frames(scene, fps, start, end)
        self.frames = frames if len(frames) else take.frames[:1]
        self.attacker = self._attacker_track("auto")
        self.bones = read.joints
        constrained = [n for n in read.joints
                       if any(c.enabled for c in self.arm.pose.bones[n].constraints)]
        if constrained:
            report({'WARNING'}, f"SwordBlock: constraints on {', '.join(constrained[:4])} act "
                   "on top of the driven pose")
        self._take0 = take.slice(0, 1)
        self._root = features.root_frames(self._take0)[0]
        # a result's local pose is in the drive's root frame: this in armature space
        self.arm_root = np.linalg.inv(_matrix(self.arm.matrix_world)) @ self._root
        if self.retarget is not None:   # the retarget out from the root frame, armature space
            self._out = self.retarget.out_factors(self._root, self._arm_inv, self._bone_scale)
        self._attacker_sword = sword_reader(scene, roles.attacker, "attacker")
        self._sword_setup(scene, read)
        self._start = (take.joints[0], take.sword[0], take.sword_normal[0]) \
            if self.retarget is None else self._guard_start(take)
        self._attacker_hash = self._hash_attacker()

        self._saved = [_Saved(self.arm)] + ([_Saved(self.sword_obj)] if self.sword_obj else [])
        self.last = None
        current, sub = scene.frame_current, scene.frame_subframe
        scene.frame_set(start)
        try:
            self.writer = PoseWriter(self.arm, read.joints)  # other bones keep the start pose
            if self.sword_obj is not None:      # start blade frame -> the object's rotation
                _, sword, normal = self._start
                f0 = orthonormal_frame(normal, sword[1] - sword[0])
                self._sword_turn = f0.T @ _matrix(self.sword_obj.matrix_world)[:3, :3]
                self._sword_own = _matrix(self.sword_obj.matrix_world)
            self.detach()
        finally:
            scene.frame_set(current, subframe=sub)
        self.reset()
        self.blend_steps = 0 if self.retarget is None else self._blend_length(take)

    def _own_rig(self, model):
        """Whether ``model`` is made on this character's own bones (no retarget)."""
        bones = self.arm.data.bones
        return all(n in bones for n in model.layout.joint_names)

    def _mapped_roles(self, model):
        """RoleParams that read the mapped bones (the scene's mapping, else one guessed from
        the bone names); SwordBlockError naming the missing joints, or for a model that is
        not on the canonical skeleton."""
        if tuple(model.layout.joint_names) != canonical.JOINT_NAMES:
            names = model.layout.joint_names
            raise SwordBlockError(
                f"model {os.path.basename(getattr(model, 'path', '') or 'model')} does not fit: "
                f"its joints ({', '.join(names[:6])}{', ...' if len(names) > 6 else ''}) are "
                f"neither bones of '{self.arm.name}' nor the canonical skeleton's")
        read = mapped.mapped_roles(self.arm, self.roles)
        self.mapping = read.mapping
        return read

    def _build_retarget(self, take):
        """The Retarget of the mapped bones, its rolls from the start pose, the sword hand's
        offset from the start grip."""
        self.retarget = mapped.build_retarget(self.arm, self._read, take)
        # the bones' world scale (an armature scaled to metres), put back on the way out
        self._bone_scale = np.linalg.norm(take.joints[0, :, :3, :3], axis=-2)
        self._arm_inv = np.linalg.inv(take.armature[0])
        self._own = self._arm_inv @ take.joints[0]     # the rig's own start pose: blend_steps
        self._feet = np.array([take.roles["left_foot"], take.roles["right_foot"]])
        arm = [take.joint_names.index(self.mapping[n])
               for n in ("RightArm", "RightForeArm", "RightHand")]
        self._arm = [int(take.parents[arm[0]])] + arm       # the bone above the arm first
        self._placed = np.concatenate([self._feet, self._arm])
        heads = (self._arm_inv @ take.joints[0, arm])[:, :3, 3]      # armature space
        self._arm_length = float(np.linalg.norm(heads[1:] - heads[:-1], axis=-1).sum())

    def _guard_start(self, take):
        """The canonical start of a retargeted drive: the generated guard (the pose the
        model was trained from; a rig's own first frame, a T-pose say, can be far from any
        it knows) stood on the rig's root frame, with the rig's sword as its hand holds it:
        (joints (J, 4, 4), sword (2, 3), normal (3,)), canonical world. The guard's bone
        lengths are the model's: a rig's own proportions block worse."""
        joints, _, _ = sparring.guard()
        r = take.roles
        g_root = features.root_frame(*(joints[r[k], :3, 3] for k in (
            "left_foot", "right_foot", "left_hip", "right_hip")))
        joints = self._root @ np.linalg.inv(g_root) @ joints
        hand, new_hand = take.joints[0, r["hand"]], joints[r["hand"]]
        to_guard = new_hand @ np.linalg.inv(hand)           # the hand's move, the sword's
        sword = take.sword[0] @ to_guard[:3, :3].T + to_guard[:3, 3]
        return joints, sword, to_guard[:3, :3] @ take.sword_normal[0]

    def _blend_length(self, take):
        """Model steps over which a retargeted drive blends from the rig's own start pose to
        the guard it steps from (``_blended``): BLEND_STEPS, or more where the way is long,
        so that the blend alone moves no joint head or sword tip faster than half its
        speed limit (the smooth step's peak speed is 1.5 times its mean). ``take``: the
        canonical take of the start."""
        joints, sword, _ = self._start
        c = self.controller
        slots = self.retarget.slots
        way = np.linalg.norm(take.joints[0, slots, :3, 3] - joints[slots, :3, 3], axis=-1)
        tip = float(np.linalg.norm(take.sword[0, 1] - sword[1]))
        need = max(float((way / c.max_step[slots]).max()), tip / c.max_tip_step)
        return max(BLEND_STEPS, int(np.ceil(3.0 * need)))

    def _blended(self, own, m, steps):
        """World or armature matrices ``m`` (..., K, 4, 4) at model ``steps`` (...,) moved
        from ``own`` (K, 4, 4), the start's, by a smooth step (3x^2 - 2x^3) over
        ``blend_steps`` (``skeleton.interpolate_matrices``): a retargeted drive starts
        from the rig's own pose, not with a jump to the guard."""
        steps = np.asarray(steps)
        if steps.min() >= self.blend_steps:
            return m
        x = np.minimum(steps / max(self.blend_steps, 1), 1.0)
        x = np.broadcast_to(x, m.shape[:-3]).ravel()
        rows = np.flatnonzero(x < 1.0)
        if rows.size == 0:
            return m
        flat = m.reshape((-1,) + m.shape[-3:])
        pairs = np.stack([np.broadcast_to(own, flat[rows].shape), flat[rows]], axis=1)
        w = x[rows] * x[rows] * (3.0 - 2.0 * x[rows])
        flat[rows] = interpolate_matrices(pairs.reshape((-1,) + m.shape[-3:]),
                                          2 * np.arange(rows.size), w)
        return flat.reshape(m.shape)

    def armature_matrices(self, locals_, steps):
        """Armature-space matrices (..., M, 4, 4) of the driven bones for poses ``locals_``
        (..., J, 4, 4) in the drive's root frame at model ``steps`` (...,) (PoseResult.local
        and .frame; a retargeted drive blends in from the rig's own pose)."""
        if self.retarget is None:
            return self.arm_root @ np.asarray(locals_)
        out = self.retarget.joints_out(locals_, self._out)
        # the rig's own bone lengths put its feet and sword hand elsewhere: the body moves so
        # that the feet are where the canonical feet are, the sword arm reaches so that the
        # hand is where the canonical hand is (the sword where the model put it), the
        # clavicle (or the bone above the arm) shrugging the shoulder towards it where the
        # arm is too short
        feet, (pivot, arm, fore, hand) = self._feet, self._arm
        placed = self.writer.placed_heads(out, self._placed)
        heads = out[..., :3, 3]
        shift = 0.5 * (heads[..., feet, :] - placed[..., :2, :]).sum(axis=-2)
        target = heads[..., hand, :] - shift        # where the placed arm must reach
        heads += shift[..., None, :]
        c, s, e, h = (placed[..., i, :] for i in range(2, 6))
        turn = turn_within(c, s, target, REACH * self._arm_length)
        out[..., pivot, :3, :3] = turn @ out[..., pivot, :3, :3]
        # the shrug moves the arm's head: the same as the target moving the other way
        target = target + s - c - (turn @ (s - c)[..., None])[..., 0]
        q1, q2 = two_bone(s, e, h, target)
        out[..., arm, :3, :3] = q1 @ out[..., arm, :3, :3]
        out[..., fore, :3, :3] = q2 @ out[..., fore, :3, :3]
        return self._blended(self._own, out, steps)

    def _sword_setup(self, scene, roles):
        """Whether the character sword follows the hand (then Blender moves it) or is a free
        object that the drive writes."""
        sword = roles.sword
        obj = scene.objects[sword.object]
        hand = roles.joints[roles.roles["hand"]]
        subtree = _hand_subtree(self.arm, hand, set(roles.joints))
        if sword.kind == 'BONE':
            if obj != self.arm or sword.bone not in subtree:
                raise SwordBlockError(
                    f"the character sword bone '{sword.bone}' must be a bone of '{self.arm.name}' "
                    f"under the sword hand '{hand}' (or use a sword object)")
            self.rigid, self.sword_obj = True, None
        elif obj.parent == self.arm and obj.parent_type == 'BONE':
            if obj.parent_bone not in subtree:
                raise SwordBlockError(
                    f"the character sword '{obj.name}' is parented to bone '{obj.parent_bone}', "
                    f"not to the sword hand '{hand}'")
            self.rigid, self.sword_obj = True, None
        else:
            self.rigid, self.sword_obj = False, obj

    def _hash_attacker(self):
        """A digest of what moves the attacker sword: the keys of it and its parents (of a
        bone sword: of the bone and its ancestors), or the transform of any that is not
        animated (an animated one's changes every frame)."""
        h = hashlib.blake2b(digest_size=16)
        role = self.roles.attacker
        obj = self.scene.objects[role.object]
        bones = None
        if role.kind == 'BONE':
            bone = obj.data.bones[role.bone]
            bones = [bone.name] + [b.name for b in bone.parent_recursive]
        while obj is not None:
            keys = _channelbag_keys(obj, bones)
            h.update(keys or np.array(obj.matrix_basis, dtype=np.float64).tobytes())
            obj, bones = obj.parent, None
        return h.digest()

    # ------------------------------------------------------------------ stepping

    def reset(self):
        """Start again from the start pose; clears the cache."""
        joints, sword, normal = self._start
        self.controller = Controller(self.model, joints, self._root, sword, normal,
                                     attacker=self._take0.attacker[0], rigid_sword=self.rigid)
        self.cache = [self.controller.current()]
        self.messages = []
        centre = joints[self.model.layout.roles["centre"], :3, 3]
        self.response = Contact(self.attacker, self.model.layout.fps, centre) \
            if self.contact else None

    def index(self, frame):
        """The model step shown at scene ``frame`` (clamped to the range)."""
        k = int(round((frame - self.frame_start) / self.step_frames))
        return min(max(k, 0), len(self.frames) - 1)

    def pose_at(self, k):
        """The PoseResult of model step ``k`` of the attacker's track (cached)."""
        while len(self.cache) <= k:
            n = len(self.cache) - 1
            segment = self.attacker[n]
            if self.response is not None:
                segment = self._responded(n)
            res = self.controller.step(*segment)
            if res.held:
                self.messages.append(res.message)
            self.cache.append(res)
        return self.cache[k]

    def simulate(self):
        """Every step of the range: the list of PoseResults, one per model frame."""
        self.pose_at(len(self.frames) - 1)
        return self.cache[:len(self.frames)]

    def attacker_path(self):
        """The attacker segments (N, 2, 3) world, one per model frame of the range, that the
        drive steps with: the contact response's path (simulated to the end), or the keyed
        track without ``contact``."""
        if self.response is None:
            return self.attacker
        self._responded(len(self.simulate()) - 1)
        return np.array(self.response.path)

    def _responded(self, k):
        """The contact response's attacker segment (2, 3) at model step ``k`` (stepped on
        as far as ``k``; the poses up to ``k`` are simulated first)."""
        cache = self.cache
        self.pose_at(k)
        while len(self.response.path) <= k:
            n = len(self.response.path)
            prev, now = world_swords([cache[max(n - 1, 0)], cache[n]])[0]   # one product
            self.response.at(n, prev, now)
        return self.response.path[k]

    def to_world(self, points):
        """Points (..., 3) of the drive's space (the canonical world of a retargeted
        character) in the character's world."""
        return points if self.retarget is None else self.retarget.points_out(points)

    def to_drive(self, points):
        """World points (..., 3) in the drive's space (``to_world``'s inverse)."""
        return points if self.retarget is None else self.retarget.points_in(points)

    def _attacker_track(self, method):
        """The keyed attacker track over the drive's frames (N, 2, 3), in the drive's space."""
        return self.to_drive(read_track(self.scene, self.roles.attacker, self.frames,
                                        method=method, report=self.report))

    def show_attacker(self):
        """Playback with the contact response: move an animated attacker sword object from
        its keyed pose at the shown step (``last``) to the response's, its blade turned the
        short way (after the animation has set it: the ``frame_change_post`` handler); the
        next frame's animation puts it back on its keys."""
        role = self.roles.attacker
        if self.response is None or self.last is None or role.kind == 'BONE':
            return
        obj = self.scene.objects.get(role.object)
        if obj is None or obj.animation_data is None or obj.animation_data.action is None:
            return                      # moved by hand: it stays where the user put it
        k = self.last.frame
        segment, keyed = self._responded(k), self.attacker[k]
        if np.abs(segment - keyed).max() < 1e-9:
            return
        m = _matrix(obj.matrix_world)
        a, b = (normalized(s[1] - s[0]) for s in (keyed, segment))
        m[:3, :3] = turn_between(a, b) @ m[:3, :3]
        m[:3, 3] = self.to_world(segment[0])
        obj.matrix_world = Matrix(m.tolist())
        self.attacker_moved = True

    def refresh_track(self):
        """Re-read the attacker's track if its keys or transform changed; True if it did."""
        digest = self._hash_attacker()
        if digest == self._attacker_hash:
            return False
        self.attacker = self._attacker_track("fast")
        self._attacker_hash = digest
        self.reset()
        return True

    def show(self, result):
        """Pose the character (and a free character sword) as ``result``."""
        self.last = result
        self.writer.write(self.armature_matrices(result.local, result.frame))
        if self.sword_obj is not None:
            self.sword_obj.matrix_world = Matrix(self.sword_matrices([result])[0].tolist())

    def sword_matrices(self, results):
        """World matrices (N, 4, 4) of the free sword object for PoseResults (a live step's
        one, a bake's all): the object's start rotation turned as the blade's frame turned
        (its scale kept), at the hilt."""
        out = np.zeros((len(results), 4, 4))
        out[:, :3, :3] = np.array([r.root[:3, :3] for r in results]) \
            @ np.array([r.sword_frame for r in results]) @ self._sword_turn
        hilt = world_swords(results)[0][:, 0]
        out[:, :3, 3] = self.to_world(hilt)
        out[:, 3, 3] = 1.0
        if self.retarget is None:
            return out
        steps = np.array([r.frame for r in results])
        return self._blended(self._sword_own[None], out[:, None], steps)[:, 0]

    def frame(self, frame):
        """Playback: show the pose of scene ``frame``; returns its PoseResult."""
        self.refresh_track()
        res = self.pose_at(self.index(frame))
        self.show(res)
        return res

    def read_attacker(self):
        """The attacker sword's current hilt and tip (world, mathutils Vectors), from its
        world matrix."""
        return self._attacker_sword.current()

    def step(self, attacker_hilt=None, attacker_tip=None):
        """Interactive: one model step from the attacker's current position (or the given
        hilt and tip), shown at once; returns the PoseResult."""
        if attacker_hilt is None:
            attacker_hilt, attacker_tip = self.read_attacker()
        if self.retarget is not None:
            attacker_hilt, attacker_tip = self.to_drive(np.array((attacker_hilt, attacker_tip)))
        res = self.controller.step(attacker_hilt, attacker_tip)
        if res.held:
            self.messages.append(res.message)
        self.show(res)
        return res

    def detach(self):
        """Unassign the character's (and a free sword's) actions while driving."""
        for saved in self._saved:
            saved.detach()

    def restore(self):
        """Put the character and its sword back as they were before the drive (an attacker
        that ``show_attacker`` moved goes back on its keys at the next frame change)."""
        for saved in self._saved:
            saved.restore()


# ---------------------------------------------------------------------- the model file

_MODELS = {}


def scene_model_path(scene):
    """The model file the Preview section names (absolute), or the bundled model."""
    path = scene.swordblock.model_path
    if path:
        return bpy.path.abspath(path)
    bundled = bundled_model_path()
    if os.path.isfile(bundled):
        return bundled
    raise SwordBlockError("no model file is set (SwordBlock > Preview: Model)")


def load_model(path):
    """Model.load, cached by path and modification time."""
    key = (os.path.abspath(path), os.path.getmtime(path) if os.path.exists(path) else 0)
    if key not in _MODELS:
        _MODELS.clear()
        _MODELS[key] = Model.load(path)
    return _MODELS[key]


def forget_models():
    """Drop the loaded models (a file load)."""
    _MODELS.clear()
