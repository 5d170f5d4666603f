"""Meshing in a worker thread, so that a long *Update Now* shows its progress and stops on Esc.

Blender handles no events while Python runs on its main thread, so an
operator that meshes inside ``execute`` cannot see Esc. :class:`BackgroundUpdates`
meshes one model at a time in a worker thread instead: what reads Blender
(the model's scene, its meshing settings) runs on the main thread before
(:func:`.update.prepare_update`, :meth:`.update.Update.plan`), what writes
Blender after (:meth:`.update.Update.finish`), and the worker runs only the
engine. The engine's progress callback returns the stop flag, so a stopped
run ends between two blocks of work with
:class:`~implicit_addon.meshing.progress.Interrupted`: the model keeps its last
good mesh and its panel says it was stopped; the models not meshed yet are
left as they are.

While it runs the live state is busy, so edits that arrive meanwhile (the
debounce timer, a driver) are queued and meshed after it
(:func:`.update.flush_queue`), never inside it.

The modal operator (:class:`~..ops.misc.IMPLICIT_OT_update` invoked from
the UI) hands its events to :meth:`BackgroundUpdates.handle`: a ``TIMER``
steps, ``ESC`` stops. Scripts and headless runs use the operator's
``execute``, which meshes in place.
"""

import threading

from ...implicit_addon.meshing.progress import Interrupted
from . import update
from .state import STATE


class BackgroundUpdates:
    """Re-mesh ``models`` one after the other in a worker thread; :meth:`handle` drives it.

    Attributes read by the operator's status line: ``current`` (the model
    meshing now), ``fraction`` and ``stage`` (its progress), ``finished``
    (names of the models meshed, or left as they were, to the end), ``stopped`` (Esc was pressed), ``errors``
    (``"Model: message"`` of the models that failed).
    """

    def __init__(self, models):
        self._todo = list(models)
        self.total = len(self._todo)
        self.current, self.fraction, self.stage = "", 0.0, ""
        self.finished, self.errors, self.stopped = [], [], False
        self._stop = threading.Event()
        self._job = self._thread = self._result = None
        self._busy = None

    # -- the operator's side -----------------------------------------------------

    def start(self):
        """Begin (main thread): mark the live state busy, start the first model."""
        self._busy = STATE.meshing()
        self._busy.__enter__()
        return self._advance()

    def handle(self, event_type, value="PRESS"):
        """One modal event: ``"RUNNING"`` while work is left, ``"DONE"`` when all is written."""
        if event_type == "ESC" and value == "PRESS":
            self.stop()
        if self._busy is None:
            return "DONE"
        return "RUNNING" if self._advance() else "DONE"

    def stop(self):
        """Stop at the engine's next progress report; the model keeps its last good mesh."""
        self.stopped = True
        self._stop.set()

    def close(self):
        """Stop and wait for the worker, write what it returned, and release the live state (the
        operator's ``cancel``: a file load or a closed window ends it)."""
        self.stop()
        while self._busy is not None and self._advance(wait=True):
            pass

    def status(self):
        """``"Implicit: Model (2/3) sample 45% - Esc to stop"`` for the status bar."""
        n = len(self.finished) + 1
        return (f"Implicit: meshing {self.current} ({n}/{self.total}) {self.stage} {self.fraction:.0%}"
                " - Esc to stop")

    # -- the work ------------------------------------------------------------------

    def _advance(self, wait=False):
        """Main thread: write what the worker finished, start the next model. False when all is done."""
        if self._thread is not None:
            if wait:
                self._thread.join()
            if self._thread.is_alive():
                return True
            self._thread.join()
            self._thread = None
            self._finish(self._job, self._result)
        while self._todo and not self._stop.is_set():
            model = self._todo.pop(0)
            job = update.prepare_update(model, None, force=True)
            if job is None:  # nothing to mesh (an instance, not writable): recorded on the model
                self._finish(None, None, model)
                continue
            job.plan()
            self._job, self._result = job, None
            self.current, self.fraction, self.stage = model.name, 0.0, ""
            self._thread = threading.Thread(target=self._work, name=f"implicit-mesh-{model.name}",
                                            daemon=True)
            self._thread.start()
            return True
        self._release()
        return False

    def _work(self):
        self._result = self._job.compute(self._progress)

    def _progress(self, fraction, stage):
        """The engine's callback (worker thread): a true return stops the meshing."""
        self.fraction, self.stage = fraction, stage
        return self._stop.is_set()

    def _finish(self, job, result, model=None):
        if job is not None:
            job.finish(result)
            model = job.model
        if isinstance(result, Interrupted):
            return  # its panel says it was stopped
        self.finished.append(model.name)
        error = model.implicit.model.last_error
        if error and not error.startswith("no sources"):
            self.errors.append(f"{model.name}: {error}")

    def _release(self):
        if self._busy is not None:
            busy, self._busy = self._busy, None
            busy.__exit__(None, None, None)
            update.flush_queue()  # the edits that arrived while it meshed
