"""Complete option sets for tests: the namespace of the generated config module
(`pygadget2.options.module_text`), built without activating it, so that one test process can
use several option sets."""

import types

from pygadget2 import options


def config_of_text(text: str, source: str = "<test options>"):
    """The config namespace of an options text (`OPT += -DNAME[=value]` lines)."""
    option_set = options.parse_options(text, source)
    namespace = {}
    exec(compile(options.module_text(option_set), "config.py", "exec"), namespace)
    cfg = types.SimpleNamespace(**{k: v for k, v in namespace.items() if not k.startswith("__")})
    cfg.SOURCE = source
    return cfg


def full_config(**flags):
    """`full_config(UNEQUALSOFTENINGS=True, FORCETEST=0.1)`: switches given True are on,
    valued flags take their value, everything else is off."""
    lines = []
    for name, value in flags.items():
        if value is True:
            lines.append("OPT += -D%s" % name)
        elif value not in (False, None, 0):
            lines.append("OPT += -D%s=%s" % (name, value))
    return config_of_text("\n".join(lines) + "\n")
