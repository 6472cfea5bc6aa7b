"""Errors that name the problem: bad scenes, unsupported plugins, bad input."""


class SceneError(ValueError):
    """A scene cannot be loaded or is not supported; the message names the file and the problem."""


class UnsupportedPluginError(SceneError):
    """A scene uses a Mitsuba plugin (or a plugin option) that the transport core does not implement."""

    def __init__(self, plugin: str, where: str, detail: str = ""):
        self.plugin = plugin
        self.where = where
        msg = f"unsupported Mitsuba plugin {plugin!r} in {where}"
        super().__init__(msg + (f": {detail}" if detail else ""))
