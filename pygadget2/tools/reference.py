"""The tables of docs/REFERENCE.md, generated from the code: every GADGET-2 compile-time option
(:data:`pygadget2.options.FLAG_ORDER`, spec options.md §2–§3) and every parameter tag
(:data:`pygadget2.parameters.TAGS`, spec parameters.md §4), with the pygadget2 modules that use
it and its status.  A pygadget2 addition (GADGET-2 has no counterpart).

    python -m pygadget2.tools.reference            # rewrite the tables in docs/REFERENCE.md
    python -m pygadget2.tools.reference --check    # exit 1 if the page is out of date

"Where" lists the modules of the ``pygadget2`` package (not the tools) whose code (docstrings
and comments left out) names the option (as ``cfg.NAME`` or ``"NAME"``) or reads the parameter
(:func:`tag_users`), besides the modules that only parse them (:mod:`pygadget2.options`,
:mod:`pygadget2.parameters`).
"""

import argparse
import ast
import os
import re
import sys

from .. import options, parameters

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGE = os.path.join(os.path.dirname(PACKAGE_DIR), "docs", "REFERENCE.md")
OPTION_PARSERS = ("options", "gnumake", "cexpr", "parameters")
TEMPLATE_MODULES = ("warmup",)  # writes a template parameter file naming every tag
BEGIN, END = "<!-- BEGIN GENERATED %s (python -m pygadget2.tools.reference) -->", "<!-- END GENERATED %s -->"


def package_sources():
    """{module name: code} of the solver package (not the tools), docstrings and comments
    removed (they name options they do not use)."""
    sources = {}
    for name in sorted(os.listdir(PACKAGE_DIR)):
        if name.endswith(".py") and name != "__init__.py":
            with open(os.path.join(PACKAGE_DIR, name), encoding="utf-8") as fh:
                sources[name[:-3]] = _code_only(fh.read())
    return sources


def _code_only(text):
    tree = ast.parse(text)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return ast.unparse(tree)


def option_users(name, sources):
    pattern = re.compile(r"(cfg\.%s\b|[\"']%s[\"'])" % (name, name))
    return [module for module, text in sources.items()
            if module not in OPTION_PARSERS and pattern.search(text)]


GETATTR_PREFIX = re.compile(r"getattr\([^,()]+,\s*[\"'](\w+)[\"']\s*\+")


def tag_users(tag, sources):
    """Modules reading `tag`: as an attribute (`params.TimeMax`), by name (`"EnergyFile"`), or by
    a constructed name (`getattr(p, "Softening" + name)`).  The parser counts only where it
    uses a tag beyond parsing (`params.OutputListFilename`)."""
    attribute = re.compile(r"\.%s\b" % re.escape(tag))
    by_name = re.compile(r"[\"']%s[\"']" % re.escape(tag))
    users = []
    for module, text in sources.items():
        if module in TEMPLATE_MODULES:
            continue
        found = attribute.search(text) or any(tag.startswith(prefix) for prefix in GETATTR_PREFIX.findall(text))
        if module != "parameters" and by_name.search(text):
            found = True
        if found:
            users.append(module)
    return users


def _kind(name):
    if name in options.INT_FLAGS:
        return "integer"
    if name in options.FLOAT_FLAGS:
        default = options.FLOAT_FLAGS[name]
        return "number (default %g)" % default if default else "number"
    return "switch"


def option_status(name, users):
    alone = frozenset([name])
    everything = frozenset(options.KNOWN_FLAGS)
    for test, message in options.BUILD_REFUSALS:
        if test(alone) and test(everything):
            return "refused: " + message
    conditions = [message for test, message in options.BUILD_REFUSALS if test(alone)]
    notes = [message for test, message in options.NOTES if re.search(r"\b%s\b" % name, message)]
    if not users:
        status = "accepted, no effect in pygadget2"
    else:
        status = "implemented"
    extra = conditions + notes
    return status + ("; " + "; ".join(extra) if extra else "")


def options_table(sources):
    rows = ["| Option | Kind | Where in pygadget2 | Status |", "|---|---|---|---|"]
    for name in options.FLAG_ORDER:
        users = option_users(name, sources)
        rows.append("| `%s` | %s | %s | %s |" % (name, _kind(name), _modules(users),
                                                 option_status(name, users).replace("|", "\\|")))
    return "\n".join(rows)


KIND_NAMES = {"S": "string", "I": "integer", "D": "number"}


def parameters_table(sources):
    rows = ["| Tag | Type | Where in pygadget2 | Changeable on restart | Status |", "|---|---|---|---|---|"]
    for tag, kind in parameters.TAGS:
        users = tag_users(tag, sources)
        status = "implemented" if users else "read and checked (no effect in pygadget2)"
        changeable = "yes" if tag in parameters.RESTART_CHANGEABLE else "no"
        rows.append("| `%s` | %s | %s | %s | %s |" % (tag, KIND_NAMES.get(kind, kind), _modules(users),
                                                      changeable, status))
    return "\n".join(rows)


def _modules(users):
    return ", ".join("`%s`" % m for m in users) if users else "(parsed only)"


def generated_sections():
    sources = package_sources()
    return {"options": options_table(sources), "parameters": parameters_table(sources)}


def render(page_text):
    """`page_text` with every generated section replaced by the current tables."""
    for key, table in generated_sections().items():
        begin, end = BEGIN % key, END % key
        start, stop = page_text.find(begin), page_text.find(end)
        if start < 0 or stop < start:
            raise ValueError("%s: markers for the %s table are missing" % (PAGE, key))
        page_text = page_text[:start + len(begin)] + "\n" + table + "\n" + page_text[stop:]
    return page_text


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the page is up to date")
    parser.add_argument("--page", default=PAGE)
    args = parser.parse_args(argv)
    with open(args.page, encoding="utf-8") as fh:
        text = fh.read()
    new = render(text)
    if args.check:
        if new != text:
            sys.stderr.write("%s is out of date: run python -m pygadget2.tools.reference\n" % args.page)
            return 1
        return 0
    if new != text:
        with open(args.page, "w", encoding="utf-8") as fh:
            fh.write(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
