"""What GNU make reads in a GADGET-2 `Makefile`: logical lines, comments, variables and the
conditionals ``ifeq/ifneq/ifdef/ifndef/else/endif`` (spec: options.md §1; GADGET-2 file:
`Makefile`, whose ``ifeq ($(SYSTYPE),"MPA")`` blocks select the machine settings).

:func:`opt_assignments` returns the assignments to ``OPT`` that make would execute, in order,
with their values expanded as make expands them.  It follows make's rules for the variables
the file itself assigns (``=``, ``:=``, ``::=``, ``?=``, ``+=``; recursive and simple flavours;
references ``$(X)``, ``${X}``, ``$X``, ``$$``) and decides every conditional it can from them,
so an ``OPT`` line inside the ``ifeq`` block of a SYSTYPE the file does not select is skipped,
as make skips it.  What it cannot decide without running make -- a condition that calls a make
function (``$(findstring ...)``), a variable the file does not assign (make would take it from
the environment or its command line), ``!=``, ``define``, ``include``, ``$(eval ...)`` -- only
matters where it could change ``OPT``: an ``OPT`` line under such a condition, or an ``OPT``
value that needs such a variable, is refused naming the file and line, never guessed.
Variables are taken from the file only (not from the environment or make's command line).
"""

import re
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

TARGET = "OPT"
MAKE_FUNCTIONS = frozenset((
    "subst", "patsubst", "strip", "findstring", "filter", "filter-out", "sort", "word",
    "wordlist", "words", "firstword", "lastword", "dir", "notdir", "suffix", "basename",
    "addsuffix", "addprefix", "join", "wildcard", "realpath", "abspath", "error", "warning",
    "info", "shell", "origin", "flavor", "foreach", "if", "or", "and", "intcmp", "call", "eval",
    "file", "value", "let", "guile"))
_ASSIGN = re.compile(r"^(?P<name>[^\s:#=$]+?|\$[({][^)}]*[)}][^\s:#=]*)\s*"
                     r"(?P<op>:::=|::=|:=|\+=|\?=|!=|=)(?P<value>.*)$")
_PREFIXES = ("override", "export", "private")

ACTIVE, INACTIVE, MAYBE = "active", "inactive", "maybe"


class MakeError(Exception):
    """The file cannot be read as make would; `problems` lists each as `file:line: text`."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class Undecidable(Exception):
    """An expansion or condition needs something only running make would know."""


# --- lines -------------------------------------------------------------------------------
def logical_lines(text: str):
    """Yield (first line number, logical line): backslash-newline continuations joined with the
    whitespace around them condensed to one space (make's rule outside recipes), then make
    comments removed (a comment also continues over a backslash-newline)."""
    physical = text.split("\n")
    i = 0
    while i < len(physical):
        start = i + 1
        line = physical[i]
        while _continued(line) and i + 1 < len(physical):
            i += 1
            line = line[:-1].rstrip() + " " + physical[i].lstrip()
        i += 1
        yield start, strip_comment(line)


def _continued(line: str) -> bool:
    trailing = len(line) - len(line.rstrip("\\"))
    return trailing % 2 == 1


def strip_comment(line: str) -> str:
    """`line` up to its first unescaped `#` (``\\#`` stands for a literal `#`)."""
    out = []
    k = 0
    while k < len(line):
        ch = line[k]
        if ch == "\\" and k + 1 < len(line) and line[k + 1] == "#":
            out.append("#")
            k += 2
            continue
        if ch == "#":
            break
        out.append(ch)
        k += 1
    return "".join(out)


# --- variables and expansion -------------------------------------------------------------
@dataclass
class Variable:
    value: str
    recursive: bool  # `=` flavour: references are expanded when the variable is used
    unknown: Optional[str] = None  # why pygadget2 cannot know the value, if it cannot


def expand(text: str, variables: Dict[str, Variable], depth: int = 0) -> str:
    """`text` with its variable references expanded as make would (raises Undecidable)."""
    if depth > 50:
        raise Undecidable("a variable refers to itself")
    out = []
    k = 0
    while k < len(text):
        ch = text[k]
        if ch != "$":
            out.append(ch)
            k += 1
            continue
        if k + 1 >= len(text):
            break
        nxt = text[k + 1]
        if nxt == "$":
            out.append("$")
            k += 2
        elif nxt in "({":
            end = _closing(text, k + 1)
            out.append(_reference(text[k + 2:end], variables, depth))
            k = end + 1
        else:
            out.append(value_of(nxt, variables, depth))
            k += 2
    return "".join(out)


def _closing(text: str, opening: int) -> int:
    pair = {"(": ")", "{": "}"}[text[opening]]
    level = 0
    for k in range(opening, len(text)):
        if text[k] == text[opening]:
            level += 1
        elif text[k] == pair:
            level -= 1
            if level == 0:
                return k
    raise Undecidable("unterminated variable reference '%s'" % text[opening - 1:])


def _reference(inner: str, variables, depth) -> str:
    word = re.match(r"[^\s,]*", inner).group(0)
    if word in MAKE_FUNCTIONS and len(word) < len(inner) and inner[len(word)] in " \t":
        raise Undecidable("it calls the make function $(%s ...)" % word)
    name = expand(inner, variables, depth + 1)
    if re.search(r"[\s:,=]", name):
        raise Undecidable("it uses $(%s), which pygadget2 does not evaluate" % inner)
    return value_of(name, variables, depth)


def known(name: str, variables) -> Variable:
    """The variable `name` if this file sets it to a value pygadget2 knows (else Undecidable)."""
    var = variables.get(name)
    if var is None:
        raise Undecidable("%s is not set in this file (make would take it from the environment "
                          "or its command line)" % name)
    if var.unknown:
        raise Undecidable(var.unknown)
    return var


def value_of(name: str, variables, depth: int = 0) -> str:
    var = known(name, variables)
    return expand(var.value, variables, depth + 1) if var.recursive else var.value


def assign(variables, name: str, op: str, raw: str) -> None:
    """Execute `name op raw` (raw: the text after the operator, leading blanks removed)."""
    if op == "!=":
        variables[name] = Variable("", False, "%s is set by the shell (!=)" % name)
        return
    old = variables.get(name)
    if op == "?=" and old is not None:
        return
    if op in ("=", "?=") or (op == "+=" and old is None):
        variables[name] = Variable(raw, True)
    elif op in (":=", "::=", ":::="):
        variables[name] = _simple(name, raw, variables)
    elif old.unknown:
        return
    elif old.recursive:
        old.value = old.value + " " + raw if old.value else raw
    else:
        new = _simple(name, raw, variables)
        old.value, old.unknown = (old.value + " " + new.value).lstrip(), new.unknown


def _simple(name, raw, variables) -> Variable:
    try:
        return Variable(expand(raw, variables), False)
    except Undecidable as why:
        return Variable("", False, "%s: %s" % (name, why))


# --- conditionals ------------------------------------------------------------------------
@dataclass
class Frame:
    """One open conditional: the state of its current branch, whether an earlier branch was
    taken (yes / no / maybe), where it started and, when undecided, why."""

    state: str
    taken: str
    line: int
    why: str = ""
    had_else: bool = False


def condition(directive: str, argument: str, variables) -> Tuple[str, str]:
    """(ACTIVE / INACTIVE / MAYBE, reason if MAYBE) of `directive argument`; ValueError if
    the syntax is invalid."""
    try:
        if directive in ("ifdef", "ifndef"):
            name = expand(argument.strip(), variables)
            if not name or re.search(r"\s", name):
                raise ValueError("%s needs one variable name" % directive)
            truth = known(name, variables).value != ""  # make's ifdef does not expand
            truth = truth if directive == "ifdef" else not truth
        else:
            first, second = _comparison(argument)
            truth = expand(first, variables) == expand(second, variables)
            truth = truth if directive == "ifeq" else not truth
    except Undecidable as why:
        return MAYBE, str(why)
    return (ACTIVE if truth else INACTIVE), ""


def _comparison(argument: str) -> Tuple[str, str]:
    """The two texts of `(a,b)`, `"a" "b"`, `'a' 'b'` (make's whitespace rules)."""
    text = argument.strip()
    if text.startswith("("):
        level = 0
        for k, ch in enumerate(text):
            if ch == "(":
                level += 1
            elif ch == ")":
                level -= 1
            elif ch == "," and level == 1:
                rest = text[k + 1:]
                if not rest.endswith(")"):
                    break
                return text[1:k].rstrip(), rest[:-1].lstrip()
        raise ValueError("invalid syntax in conditional")
    match = re.fullmatch(r"""("[^"]*"|'[^']*')\s+("[^"]*"|'[^']*')""", text)
    if not match:
        raise ValueError("invalid syntax in conditional")
    return match.group(1)[1:-1], match.group(2)[1:-1]


class Reader:
    """Reads one file line by line as make does (see the module docstring)."""

    def __init__(self, source: str):
        self.source = source
        self.variables: Dict[str, Variable] = {}
        self.frames: List[Frame] = []
        self.problems: List[str] = []
        self.events: List[Tuple[int, str, str, bool]] = []  # (line, op, text, expanded)
        self.define_depth = 0
        self.in_rule = False

    def where(self, lineno: int) -> str:
        return "%s:%d" % (self.source, lineno)

    def context(self) -> Tuple[str, Optional[Frame]]:
        if any(f.state == INACTIVE for f in self.frames):
            return INACTIVE, None
        undecided = [f for f in self.frames if f.state == MAYBE]
        return (MAYBE, undecided[-1]) if undecided else (ACTIVE, None)

    def read(self, text: str) -> None:
        for lineno, line in logical_lines(text):
            self.line(lineno, line)
        for frame in self.frames:
            self.problems.append("%s: missing endif for this conditional" % self.where(frame.line))

    def line(self, lineno: int, line: str) -> None:
        if self.define_depth:
            first = line.split()[:1]
            if first == ["endef"]:
                self.define_depth -= 1
            elif first == ["define"]:
                self.define_depth += 1
            return
        if line.startswith("\t") and self.in_rule:
            return  # a recipe line: the shell runs it, make does not read it
        stripped = line.lstrip()  # trailing blanks belong to a variable's value
        if not stripped.strip():
            return
        words = stripped.split(None, 1)
        directive, argument = words[0], (words[1] if len(words) > 1 else "")
        if directive in ("ifeq", "ifneq", "ifdef", "ifndef"):
            self.open_conditional(lineno, directive, argument)
        elif directive == "else":
            self.else_branch(lineno, argument)
        elif directive == "endif":
            if not self.frames:
                self.problems.append("%s: endif without a conditional" % self.where(lineno))
            else:
                self.frames.pop()
        else:
            self.statement(lineno, stripped, directive, argument)

    def open_conditional(self, lineno, directive, argument):
        if self.context()[0] == INACTIVE:
            self.frames.append(Frame(INACTIVE, "yes", lineno))
            return
        state, why = self.decide(lineno, directive, argument)
        taken = {ACTIVE: "yes", INACTIVE: "no", MAYBE: "maybe"}[state]
        self.frames.append(Frame(state, taken, lineno, why))

    def decide(self, lineno, directive, argument):
        try:
            return condition(directive, argument, self.variables)
        except ValueError as exc:
            self.problems.append("%s: %s" % (self.where(lineno), exc))
            return MAYBE, str(exc)

    def else_branch(self, lineno, argument):
        if not self.frames:
            self.problems.append("%s: else without a conditional" % self.where(lineno))
            return
        frame = self.frames[-1]
        if frame.had_else:
            self.problems.append("%s: only one 'else' per conditional" % self.where(lineno))
        words = argument.split(None, 1)
        if words and words[0] in ("ifeq", "ifneq", "ifdef", "ifndef"):
            if frame.taken == "yes":
                frame.state = INACTIVE
                return
            state, why = self.decide(lineno, words[0], words[1] if len(words) > 1 else "")
        else:
            frame.had_else = True
            state, why = ACTIVE, ""
        if frame.taken == "yes":
            frame.state = INACTIVE
        elif frame.taken == "no":
            frame.state, frame.why, frame.line = state, why, lineno
            frame.taken = {ACTIVE: "yes", INACTIVE: "no", MAYBE: "maybe"}[state]
        else:  # an earlier branch may have been taken
            frame.state = INACTIVE if state == INACTIVE else MAYBE
            frame.taken = "yes" if state == ACTIVE else "maybe"
            if state == MAYBE:
                frame.why, frame.line = why, lineno

    def statement(self, lineno, stripped, directive, argument):
        state, frame = self.context()
        if state == INACTIVE:
            if directive == "define":
                self.define_depth += 1
            return
        while directive in _PREFIXES and argument:
            stripped = argument
            words = stripped.split(None, 1)
            directive, argument = words[0], (words[1] if len(words) > 1 else "")
        if directive in ("include", "-include", "sinclude"):
            self.problems.append("%s: '%s': pygadget2 reads only this file, not the files it "
                                 "includes (put the OPT lines here)" % (self.where(lineno), stripped))
            return
        if stripped.startswith("$(eval") or stripped.startswith("${eval"):
            self.problems.append("%s: $(eval ...) is not evaluated by pygadget2" % self.where(lineno))
            return
        if directive in ("define", "undefine"):
            self.define_or_undefine(lineno, directive, argument, state)
            return
        match = _ASSIGN.match(stripped)
        if not match:
            self.in_rule = self.in_rule or (":" in stripped and directive not in ("export", "unexport", "vpath"))
            return
        self.in_rule = False
        self.assignment(lineno, match.group("name"), match.group("op"),
                        match.group("value").lstrip(), state, frame)

    def define_or_undefine(self, lineno, directive, argument, state):
        name = argument.split()[0] if argument.split() else ""
        if directive == "define":
            self.define_depth += 1
        if name == TARGET:
            self.problems.append("%s: OPT set with %s: use OPT += lines" % (self.where(lineno), directive))
        elif directive == "define" or state == MAYBE:
            self.variables[name] = Variable("", False, "%s is set by %s on line %d" % (name, directive, lineno))
        else:
            self.variables.pop(name, None)

    def expanded(self, lineno, text, what) -> Optional[str]:
        """`text` expanded, or None after recording why it cannot be (`what` names it)."""
        try:
            return expand(text, self.variables)
        except Undecidable as why:
            self.problems.append("%s: %s: %s" % (self.where(lineno), what, why))
            return None

    def assignment(self, lineno, name, op, raw, state, frame):
        if "$" in name:
            name = self.expanded(lineno, name, "cannot tell which variable this line sets")
            if name is None:
                return
        if state == MAYBE:
            if name == TARGET:
                self.problems.append(
                    "%s: OPT line inside the conditional of line %d, which pygadget2 cannot "
                    "decide (%s); make it unconditional or set what it tests in this file"
                    % (self.where(lineno), frame.line, frame.why))
            else:
                self.variables[name] = Variable("", False, "%s is set inside the conditional of "
                                                "line %d, which pygadget2 cannot decide (%s)"
                                                % (name, frame.line, frame.why))
            return
        if name == TARGET:
            self.opt_event(lineno, op, raw)
        assign(self.variables, name, op, raw)

    def opt_event(self, lineno, op, raw):
        old = self.variables.get(TARGET)
        if op == "?=" and old is not None:
            return
        if op == "!=" or re.search(r"\$[({]%s[)}]" % TARGET, raw):
            self.problems.append("%s: OPT %s; set it with OPT = or OPT += lines" % (
                self.where(lineno), "is set by the shell (!=)" if op == "!=" else "refers to itself"))
            return
        simple = op in (":=", "::=", ":::=") or (op == "+=" and old is not None and not old.recursive)
        text = raw
        if simple and "$" in raw:
            text = self.expanded(lineno, raw, "cannot expand this OPT value")
            if text is None:
                return
        self.events.append((lineno, "+=" if op == "+=" and old is not None else "=", text, simple))

    def opt_values(self) -> List[Tuple[int, str, str]]:
        """(line, "=" or "+=", expanded text) of every executed OPT assignment."""
        out = []
        for lineno, op, text, expanded in self.events:
            if not expanded and "$" in text:
                text = self.expanded(lineno, text, "cannot expand this OPT value")
                if text is None:
                    continue
            out.append((lineno, op, text))
        return out


def opt_assignments(text: str, source: str) -> List[Tuple[int, str, str]]:
    """The OPT assignments make would execute in `text`: (line, "=" (restart the list) or
    "+=", expanded value).  Raises MakeError listing every problem with file and line."""
    reader = Reader(source)
    reader.read(text)
    values = reader.opt_values()
    if reader.problems:
        raise MakeError(reader.problems)
    return values
