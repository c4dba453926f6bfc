"""Slotted actions (Blender 4.5 and 5.0) and bulk F-curve keys: the one place that makes an
action, a slot and its channel bag, reads the bag an object's animation uses, makes F-curves,
and writes a block of keys with ``keyframe_points.add`` + ``foreach_set`` (as glTF-Blender-IO's
make_fcurve). ``slot_channelbag`` and ``new_fcurve`` are where 4.5 LTS and 5.0 differ."""

import bpy
import numpy as np
from bpy_extras import anim_utils

# An object's (or pose bone's) transform channels and their sizes.
TRANSFORM_CHANNELS = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3,
                      "rotation_axis_angle": 4, "scale": 3}


def slot_channelbag(action, slot):
    """The channel bag of ``slot`` in ``action``'s first keyframe strip, made (with the layer
    and the strip) when missing. Blender 5.0 has this as
    ``anim_utils.action_ensure_channelbag_for_slot``; 4.5 lacks it and takes the same
    layer/strip route here."""
    ensure = getattr(anim_utils, "action_ensure_channelbag_for_slot", None)
    if ensure is not None:
        return ensure(action, slot)
    layer = action.layers[0] if action.layers else action.layers.new("Layer")
    strip = layer.strips[0] if layer.strips else layer.strips.new(type='KEYFRAME')
    return strip.channelbag(slot, ensure=True)


def new_fcurve(channelbag, data_path, index=0, group=None):
    """A new F-curve ``data_path[index]`` in ``channelbag``, in the F-curve group ``group``
    (made when missing) unless None. Blender 4.5's ``fcurves.new`` takes no ``group_name``;
    assigning the group puts the F-curve at the end of the group as ``group_name`` does in 5.0."""
    fc = channelbag.fcurves.new(data_path, index=index)
    if group:
        fc.group = channelbag.groups.get(group) or channelbag.groups.new(group)
    return fc


def add_slot(action, obj):
    """A new slot of ``action`` for object ``obj`` and its channel bag: ``(slot, bag)``."""
    slot = action.slots.new(id_type='OBJECT', name=obj.name)
    return slot, slot_channelbag(action, slot)


def new_action(obj, name):
    """A fresh action ``name`` with one slot for ``obj``, assigned to ``obj``:
    ``(action, channelbag)``."""
    action = bpy.data.actions.new(name)
    slot, bag = add_slot(action, obj)
    anim = obj.animation_data_create()
    anim.action = action
    anim.action_slot = slot
    return action, bag


def ensure_channelbag(obj, name):
    """The channel bag of ``obj``'s assigned action slot, making the action (``name``) and
    the slot when it has none."""
    anim = obj.animation_data_create()
    if anim.action is None:
        anim.action = bpy.data.actions.new(name)
    if anim.action_slot is None:
        anim.action_slot = anim.action.slots.new(id_type='OBJECT', name=obj.name)
    return slot_channelbag(anim.action, anim.action_slot)


def assigned_channelbag(id_data):
    """The channel bag of the action slot assigned to ``id_data``, or None (no animation
    data, action, slot or bag)."""
    anim = getattr(id_data, "animation_data", None)
    if anim is None or anim.action is None or anim.action_slot is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)


def key_columns(channelbag, data_path, frames, values, *, group=None, interpolation=None):
    """New F-curves ``data_path``, one per column of ``values`` (N, k) (array index = column),
    keyed at ``frames`` (N,) in one ``foreach_set`` each; ``interpolation`` (e.g. 'LINEAR')
    for every key, None keeps Blender's default. Returns the F-curves."""
    values = np.asarray(values, dtype=np.float64)
    n = len(frames)
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    kinds = None
    if interpolation is not None:
        item = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[interpolation]
        kinds = np.full(n, item.value, dtype=np.int32)
    curves = []
    for index in range(values.shape[-1]):
        fc = new_fcurve(channelbag, data_path, index, group)
        fc.keyframe_points.add(n)
        co[:, 1] = values[:, index]
        fc.keyframe_points.foreach_set("co", co.ravel())
        if kinds is not None:
            fc.keyframe_points.foreach_set("interpolation", kinds)
        fc.update()
        curves.append(fc)
    return curves
