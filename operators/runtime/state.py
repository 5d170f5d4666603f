"""What the Blender layer remembers between calls: one :class:`LiveState`, :data:`STATE`.

Everything is in-session memory about objects, keyed by ``ID.session_uid``:
an integer Blender gives each datablock for the session, kept across
renames (and undo's internal reallocation), never given to another
datablock. So renaming a model or a source keeps its state, and a model
deleted and rebuilt under the same names starts fresh: state keyed by
*name* would hand the new model the old one's "already meshed" signature
and leave it empty.

Nothing here must outlive the file it describes: :meth:`LiveState.clear` runs
on file load (``load_post``) and on register / unregister. None of it is
needed after a reload either (signatures, re-meshers, the frame history are
rebuilt by the first update), so nothing is stored in the .blend.

Other modules read and change the state only through the methods below;
no module patches another's globals.
"""

import collections
import contextlib

import bpy

#: Integer frames of scene dicts kept per model for the backward-difference velocity.
HISTORY_FRAMES = 4
#: Arrival times of a model's last real edits kept for the preview policy (:mod:`.preview`).
EDIT_TIMES = 4


def uid(id_data):
    """The session-wide key of a datablock (of the original for an evaluated copy)."""
    return getattr(id_data, "original", id_data).session_uid


class LiveState:
    """The add-on's in-session memory, one instance (:data:`STATE`).

    Per model: the time of its last queued change, the signature of the scene
    dict last meshed into which mesh and at which level (preview / viewport),
    that scene dict (the overlay draws it), its incremental re-mesher per
    level, the arrival times of its last real edits and what a meshing cost
    at each level (the preview policy's inputs), the last frame the frame
    handler wrote and a short history of frames; per object: the model it
    belonged to when last meshed. Plus flags: meshing in progress, render in progress, frame
    handlers suspended (bake, animated export), and the overlay's draw handle.
    """

    def __init__(self):
        # Flags follow running code (``with`` blocks, a render), not the file: clear() keeps them.
        self._busy = 0  # depth of meshing in progress
        self._suspended = 0  # depth of frame-handler suspension
        self._rendering = False
        self.draw_handle = None  # the overlay's SpaceView3D draw handler (survives file loads)
        self.clear()

    def clear(self):
        """Forget everything about the current file (load_post, register, unregister)."""
        self._names = {}  # uid -> last known object name: a fast first guess for find()
        self._pending = {}  # model uid -> time.monotonic() of its last queued change
        self._queued_at = {}  # model uid -> the same, kept after the queue is emptied
        self._edits = {}  # model uid -> deque of the arrival times of its last edits
        self._costs = {}  # model uid -> {level: seconds of its last meshing at that level}
        self._fresh_frames = {}  # model uid -> frames left to mesh from scratch (update.mesh_for_frame)
        self._signatures = {}  # model uid -> (mesh uid, signature of the dict last meshed, level)
        self._scenes = {}  # model uid -> the scene dict last meshed
        self._members = {}  # object uid -> model uid it belonged to when that model was last meshed
        self._conflicts = set()  # model uids refused for sharing a mesh with a model with sources
        self._remeshers = {}  # model uid -> {level: implicit_addon.meshing.remesh.Remesher}
        self._reuses = {}  # model uid -> implicit_addon.scene.reuse.SceneReuse (the last build's parts)
        self._frames = {}  # model uid -> {"frame", "mode", "sig"} of the frame handler's last write
        self._history = {}  # model uid -> {integer frame: scene dict}
        self._caches = {}  # cache directory -> (index mtime, Cache)

    # -- objects by key --------------------------------------------------------

    def key(self, obj):
        """``obj``'s key, remembering its name to find it again cheaply."""
        k = uid(obj)
        self._names[k] = obj.name
        return k

    def find(self, key):
        """The object with session uid ``key`` in ``bpy.data.objects``, or ``None`` (deleted)."""
        obj = bpy.data.objects.get(self._names.get(key, ""))
        if obj is not None and obj.session_uid == key:
            return obj
        for obj in bpy.data.objects:  # renamed since: one scan, then known again
            if obj.session_uid == key:
                self._names[key] = obj.name
                return obj
        return None

    # -- the live queue ----------------------------------------------------------

    def queue(self, model, when):
        k = self.key(model)
        self._pending[k] = self._queued_at[k] = when
        times = self._edits.setdefault(k, collections.deque(maxlen=EDIT_TIMES))
        if not times or times[-1] != when:
            times.append(when)

    def is_queued(self, model):
        return uid(model) in self._pending

    def has_pending(self):
        return bool(self._pending)

    def pending(self):
        """``[(model, time of its last change)]``; deleted models are dropped."""
        out = []
        for k, t in list(self._pending.items()):
            obj = self.find(k)
            if obj is None:
                del self._pending[k]
            else:
                out.append((obj, t))
        return out

    def unqueue(self, model):
        self._pending.pop(uid(model), None)

    def take_pending(self):
        """Every queued model (and empty the queue)."""
        out = [m for m, _ in self.pending()]
        self._pending.clear()
        return out

    def clear_queue(self):
        self._pending.clear()

    @property
    def busy(self):
        """True while a model is being meshed: edits arriving now are queued for after."""
        return self._busy > 0

    @contextlib.contextmanager
    def meshing(self):
        self._busy += 1
        try:
            yield
        finally:
            self._busy -= 1

    # -- what each model was last meshed from ------------------------------------

    def is_unchanged(self, model, signature, level="VIEWPORT"):
        """True when ``model``'s mesh already holds the surface of ``signature`` at ``level``."""
        return self._signatures.get(uid(model)) == (_mesh_key(model), signature, level)

    def remember_signature(self, model, signature, level="VIEWPORT"):
        """``model``'s mesh now holds ``signature`` at ``level``."""
        self._signatures[self.key(model)] = (_mesh_key(model), signature, level)

    def not_an_edit(self, model):
        """The last queued change of ``model`` changed nothing (the echo of the add-on's
        own write, a selection): it leaves :meth:`edit_times`."""
        k = uid(model)
        times, t = self._edits.get(k), self._queued_at.get(k)
        if times and times[-1] == t:
            times.pop()

    def level_on_screen(self, model):
        """The level of the mesh ``model`` shows (``"PREVIEW"``, ``"VIEWPORT"``...), or ``None``."""
        hit = self._signatures.get(uid(model))
        return hit[2] if hit is not None and hit[0] == _mesh_key(model) else None

    def previewed(self):
        """The models whose mesh on screen is the preview level (waiting to be refined)."""
        out = []
        for k, hit in list(self._signatures.items()):
            if hit[2] == "PREVIEW":
                obj = self.find(k)
                if obj is not None and _mesh_key(obj) == hit[0]:
                    out.append(obj)
        return out

    def edit_times(self, model):
        """Arrival times of ``model``'s last edits, oldest first (queued changes, less those
        found to change nothing), the pending one included."""
        return list(self._edits.get(uid(model), ()))

    def note_cost(self, model, level, seconds):
        self._costs.setdefault(self.key(model), {})[level] = seconds

    def cost(self, model, level):
        """Seconds ``model``'s last meshing at ``level`` took (``None`` before the first)."""
        return self._costs.get(uid(model), {}).get(level)

    def forget_signatures(self):
        """Undo/redo may restore meshes and sources separately: re-check every model."""
        self._signatures.clear()

    def set_last_scene(self, model, scene_dict):
        self._scenes[self.key(model)] = scene_dict

    def last_scene(self, model):
        """The scene dict ``model`` was last meshed from (``None`` before the first)."""
        return self._scenes.get(uid(model))

    def scene_keys(self):
        """Keys of the models with a remembered scene dict (deleted ones too, until cleared)."""
        return set(self._scenes)

    def note_members(self, model, objects):
        """``objects`` are ``model``'s tree now: a later edit of one (re-parented away,
        deleted under it) still re-meshes ``model``."""
        m = self.key(model)
        for o in objects:
            self._members[self.key(o)] = m

    def former_model(self, obj):
        """The model ``obj`` belonged to when that model was last meshed, or ``None``."""
        k = self._members.get(uid(obj))
        return self.find(k) if k is not None else None

    def add_conflict(self, model):
        self._conflicts.add(self.key(model))

    def take_conflict(self, model):
        """True (once) if ``model`` was refused for a shared mesh: re-check it in full."""
        k = uid(model)
        if k in self._conflicts:
            self._conflicts.discard(k)
            return True
        return False

    def conflict_models(self):
        return [o for o in (self.find(k) for k in list(self._conflicts)) if o is not None]

    def remesher(self, model, make, level="VIEWPORT"):
        """``model``'s incremental re-mesher for ``level`` (made by ``make()`` on first use).

        One per level: each diffs the engine model against its own last run
        at its own voxel size, so a drag at the preview level and the refine
        at the viewport level are both incremental. A stale re-mesher (after
        an undo) is never wrong, merely slower once.
        """
        k = self.key(model)
        if k not in self._remeshers:
            self.forget_deleted()  # a new model: a good moment to free what deleted ones held
        per_level = self._remeshers.setdefault(k, {})
        if level not in per_level:
            per_level[level] = make()
        return per_level[level]

    def scene_reuse(self, model, make):
        """``model``'s :class:`~implicit_addon.scene.reuse.SceneReuse` (made by ``make()`` on first
        use): the engine scene it last built, for the next build to reuse what an edit left."""
        k = self.key(model)
        hit = self._reuses.get(k)
        if hit is None:
            hit = self._reuses[k] = make()
        return hit

    def forget_deleted(self):
        """Drop what is kept for models that no longer exist (meshes, scene dicts)."""
        alive = {o.session_uid for o in bpy.data.objects}
        for table in (self._remeshers, self._reuses, self._scenes, self._signatures, self._frames,
                      self._history, self._names, self._members, self._queued_at, self._edits, self._costs,
                      self._fresh_frames):
            for gone in [k for k in table if k not in alive]:
                del table[gone]
        self._conflicts &= alive

    def existing_remesher(self, model, level="VIEWPORT"):
        return self._remeshers.get(uid(model), {}).get(level)

    def forget_remeshers(self):
        self._remeshers.clear()
        self._reuses.clear()

    # -- frame handler -------------------------------------------------------------

    def set_fresh_frames(self, model, n):
        self._fresh_frames[self.key(model)] = n

    def take_fresh_frame(self, model):
        """True (and one fewer left) while ``model``'s frames mesh from scratch."""
        k = uid(model)
        left = self._fresh_frames.get(k, 0)
        if left <= 0:
            return False
        self._fresh_frames[k] = left - 1
        return True

    def last_frame(self, model):
        """``{"frame", "mode", "sig"}`` of the frame handler's last write of ``model``, or ``None``."""
        return self._frames.get(uid(model))

    def remember_frame(self, model, frame, render, scene_dict, signature):
        k = self.key(model)
        self._frames[k] = {"frame": frame, "mode": render, "sig": signature}
        if float(frame).is_integer():
            h = self._history.setdefault(k, {})
            h[int(frame)] = scene_dict
            for f in sorted(h)[:-HISTORY_FRAMES]:
                del h[f]

    def scene_at_frame(self, model, frame):
        """The scene dict ``model`` was meshed from at integer ``frame`` (recent frames only)."""
        return self._history.get(uid(model), {}).get(frame)

    def forget_frame(self, model):
        """The next frame change re-checks ``model`` (after a bake or a cleared cache)."""
        self._frames.pop(uid(model), None)

    def forget_frames(self):
        self._frames.clear()

    def cached(self, directory, mtime, open_cache):
        """The bake cache of ``directory`` whose index has ``mtime``, opened once per index version."""
        hit = self._caches.get(directory)
        if hit is None or hit[0] != mtime:
            cache = open_cache(directory)
            if cache is None:
                return None
            hit = self._caches[directory] = (mtime, cache)
        return hit[1]

    def forget_cache(self, directory):
        self._caches.pop(directory, None)

    # -- renders and frame-handler suspension ------------------------------------

    def render_started(self):
        self._rendering = True

    def render_finished(self):
        self._rendering = False

    @property
    def rendering(self):
        """True between render_init and render_complete / render_cancel."""
        return self._rendering

    @contextlib.contextmanager
    def frames_suspended(self):
        """Frame changes inside do not re-mesh (a bake or an export steps through frames itself)."""
        self._suspended += 1
        try:
            yield
        finally:
            self._suspended -= 1

    @property
    def frames_are_suspended(self):
        return self._suspended > 0


def _mesh_key(model):
    return model.data.session_uid if model.data is not None else None


#: The one state object of the Blender layer.
STATE = LiveState()
