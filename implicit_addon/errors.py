"""Errors raised by the field engine.

Every error the engine raises for bad user input is a :class:`ModelError`
carrying the *path* of the offending value inside the model description
(``root.children[3].radius``), so that front-ends (the CLI, the Blender
panel) can show one clear line instead of a traceback.
"""


class ModelError(ValueError):
    """Invalid model description or parameter.

    Parameters
    ----------
    path : str
        Where the bad value sits, e.g. ``"root.children[3].radius"``.
        Empty when the error is not tied to one value.
    message : str
        What is wrong, e.g. ``"must be > 0"``.
    """

    def __init__(self, path, message):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class BudgetError(ModelError):
    """A request (grid resolution, element count) exceeds the memory budget."""
