"""The pose writer: armature-space matrices of the feature joints -> every bone's
``matrix_basis``, computed in numpy and written with one ``foreach_set``.

Bones outside the feature set keep their own local transform (their ``matrix_basis`` when
the writer was made). A feature bone's armature matrix is

    pose[j] = pose[a] @ C[j] @ basis[j]        (a = nearest feature ancestor)
    pose[j] = C[j] @ basis[j]                  (no feature ancestor: a feature root)

where ``C[j]`` chains the rest offsets and the fixed bases of the bones between ``a`` and
``j`` (skeleton.py's formula, default inheritance), so the whole pose inverts in one
batched step (``skeleton.basis_for``). Only feature roots take a location; every other bone keeps its basis
translation, so bone lengths never change.
"""

import numpy as np

from ...core.errors import SwordBlockError
from ...core.motion import skeleton

CLASSES = ()


def _get_matrices(collection, attr):
    flat = np.empty(len(collection) * 16, dtype=np.float32)
    collection.foreach_get(attr, flat)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)


class PoseWriter:
    """Writes feature-joint poses to an armature object in one call.

    Args:
        armature_object: the character's armature object.
        feature_joint_names: the feature bones, in the layout's order.
    """

    def __init__(self, armature_object, feature_joint_names):
        self.object = armature_object
        pbones = armature_object.pose.bones
        names = [pb.name for pb in pbones]
        index = {n: i for i, n in enumerate(names)}
        missing = [n for n in feature_joint_names if n not in index]
        if missing:
            raise SwordBlockError(
                f"Armature '{armature_object.name}' has no bone {', '.join(missing)}")
        parents = [index[pb.parent.name] if pb.parent else -1 for pb in pbones]
        if any(p >= b for b, p in enumerate(parents)):
            raise SwordBlockError(f"Armature '{armature_object.name}': bones are not ordered "
                                  "parents first")
        self.names = tuple(names)
        self.parents = np.array(parents)
        self.feature = np.array([index[n] for n in feature_joint_names])
        self.rest = _get_matrices(armature_object.data.bones, "matrix_local")
        self._check_inheritance(pbones)
        self.refresh()

    def _check_inheritance(self, pbones):
        needed = set()
        for b in self.feature:
            while b >= 0 and b not in needed:
                needed.add(b)
                b = self.parents[b]
        for b in sorted(needed):
            bone = pbones[b].bone
            if not bone.use_inherit_rotation or bone.inherit_scale != 'FULL' \
                    or not bone.use_local_location:
                raise SwordBlockError(
                    f"Bone '{bone.name}' does not use the default inheritance (inherit rotation, "
                    "full scale, local location); SwordBlock cannot pose it")

    def refresh(self):
        """Re-read the bases of the bones outside the feature set (call after the user
        changed them)."""
        basis = _get_matrices(self.object.pose.bones, "matrix_basis")
        self.basis = basis
        self._buffer = np.ascontiguousarray(basis.transpose(0, 2, 1), dtype=np.float32)
        offsets = skeleton.rest_offsets(self.rest, self.parents)
        is_feature = np.zeros(len(self.names), dtype=bool)
        is_feature[self.feature] = True
        slot = {int(b): j for j, b in enumerate(self.feature)}
        chain = np.empty((len(self.feature), 4, 4))
        fparent = np.empty(len(self.feature), dtype=int)
        for j, b in enumerate(self.feature):
            m = offsets[b]
            a = self.parents[b]
            while a >= 0 and not is_feature[a]:
                m = offsets[a] @ basis[a] @ m
                a = self.parents[a]
            chain[j] = m
            fparent[j] = slot[a] if a >= 0 else -1
        self.feature_parents = fparent
        self._chain_inv = np.linalg.inv(chain)
        self._child_slots = np.flatnonzero(fparent >= 0)
        self._child_translation = basis[self.feature[self._child_slots], :3, 3]
        # a feature bone's head in its feature parent's frame (the chain and its own
        # basis translation), and the chains up to the feature roots: ``placed_heads``
        own = (chain[:, :3, :3] @ basis[self.feature, :3, 3, None])[..., 0]
        self._head_offsets = (chain[:, :3, 3] + own)[..., None]
        self._fparent_index = np.maximum(fparent, 0)
        self._root_of, self._ancestry = skeleton.chains(fparent)

    def bases(self, matrices):
        """Feature bones' ``matrix_basis`` (..., J, 4, 4) for armature-space ``matrices``.
        Only feature roots take a location: the others keep their basis translation."""
        out = skeleton.basis_for(self._chain_inv, self.feature_parents, matrices)
        heads = out[..., :3, 3]                 # a view: (..., J, 3)
        heads[..., self._child_slots, :] = self._child_translation
        return out

    def placed_heads(self, matrices, slots):
        """Armature-space heads (..., len(slots), 3) that the feature ``slots`` get when
        the feature bones are written as ``matrices`` (``write``): their rotations, but
        their own bone offsets from their parents (only feature roots take a location)."""
        m = np.asarray(matrices)
        turned = (m[..., self._fparent_index, :3, :3] @ self._head_offsets)[..., 0]
        slots = np.asarray(slots)
        return m[..., :3, 3][..., self._root_of[slots], :] + self._ancestry[slots] @ turned

    def write(self, matrices):
        """Pose the armature so that the feature bones' armature-space matrices are
        ``matrices`` (J, 4, 4); all bones in one ``foreach_set``."""
        self._buffer[self.feature] = np.swapaxes(self.bases(matrices), -1, -2)
        self.object.pose.bones.foreach_set("matrix_basis", self._buffer.ravel())
        self.object.update_tag()    # foreach_set does not tag the depsgraph itself

    def write_world(self, world):
        """Like ``write`` from world matrices (J, 4, 4)."""
        inv = np.linalg.inv(np.array(self.object.matrix_world, dtype=np.float64))
        self.write(inv @ np.asarray(world, dtype=np.float64))

    def read(self):
        """The feature bones' current armature-space matrices (J, 4, 4) (evaluated pose)."""
        return _get_matrices(self.object.pose.bones, "matrix")[self.feature]
