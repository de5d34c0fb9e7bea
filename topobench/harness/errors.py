"""User-facing errors: one clear sentence, exit code 2, no traceback (``--debug`` shows it)."""


class UserError(Exception):
    """An error caused by the user's input (bad name, bad option, bad file): printed as one line."""


class PluginNotFound(UserError, KeyError):
    """An unknown plugin name; the message lists what is registered and suggests the closest names."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""
