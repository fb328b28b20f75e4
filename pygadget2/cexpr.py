"""C constant expressions, as the C compiler evaluates a `-DNAME=value` of GADGET-2's Makefile
(spec: options.md §1 values; GADGET-2 uses PMGRID, PLACEHIGHRESREGION, SELECTIVE_NO_GRAVITY and
MAKEGLASS in int/long expressions such as ``(1 << P[i].Type) & (SELECTIVE_NO_GRAVITY)``, and the
floating flags in double ones).

Literals, operators ``+ - * / % << >> & | ^ ~`` and parentheses, with C's types on an LP64
machine (int 32 bits, long 64): an integer literal is int, unsigned int, long or unsigned long
by its value and suffix (C11 6.4.4.1), operands meet in the usual arithmetic conversions,
unsigned arithmetic wraps, division truncates, ``f`` makes a float (rounded to single
precision).  What C leaves undefined -- a signed result that does not fit its type
(``1<<31``), a shift by a negative count or by the width of the type or more (``1<<64``), a
division by zero -- raises :class:`Undefined` instead of giving some number.
"""

import re
import struct
from dataclasses import dataclass

INTEGER_TYPES = {"int": (32, True), "unsigned int": (32, False),
                 "long": (64, True), "unsigned long": (64, False)}
FLOAT_TYPES = ("float", "double")


class Undefined(ValueError):
    """The expression is valid C syntax but its value is undefined in C."""


@dataclass(frozen=True)
class CValue:
    value: object  # int, or float for the floating types
    ctype: str

    @property
    def integer(self) -> bool:
        return self.ctype in INTEGER_TYPES


def _limits(ctype):
    width, signed = INTEGER_TYPES[ctype]
    return (-(1 << (width - 1)), (1 << (width - 1)) - 1) if signed else (0, (1 << width) - 1)


def _fits(value, ctype) -> bool:
    low, high = _limits(ctype)
    return low <= value <= high


def _single(value: float) -> float:
    return struct.unpack("f", struct.pack("f", value))[0]


def integer_result(value: int, ctype: str, what: str) -> CValue:
    """`value` as `ctype`: wrapped if unsigned, Undefined if a signed type cannot hold it."""
    width, signed = INTEGER_TYPES[ctype]
    if not signed:
        return CValue(value % (1 << width), ctype)
    if not _fits(value, ctype):
        raise Undefined("%s = %d overflows %s (undefined in C)" % (what, value, ctype))
    return CValue(value, ctype)


def integer_literal(text: str) -> CValue:
    """An integer constant with its C type (LP64, C11 6.4.4.1)."""
    match = re.fullmatch(r"(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)([uU]?(?:ll|LL|l|L)?|(?:ll|LL|l|L)[uU])",
                         text)
    if not match:
        raise ValueError("malformed integer constant %s" % text)
    digits, suffix = match.groups()
    if digits[:2].lower() == "0x":
        value = int(digits, 16)
    else:
        value = int(digits, 8) if len(digits) > 1 and digits[0] == "0" else int(digits)
    decimal = not digits.startswith("0") or digits == "0"
    unsigned, long_ = "u" in suffix.lower(), "l" in suffix.lower()
    if unsigned:
        candidates = ("unsigned long",) if long_ else ("unsigned int", "unsigned long")
    elif decimal:
        candidates = ("long",) if long_ else ("int", "long")
    else:
        candidates = ("long", "unsigned long") if long_ else ("int", "unsigned int", "long", "unsigned long")
    for ctype in candidates:
        if _fits(value, ctype):
            return CValue(value, ctype)
    raise ValueError("integer constant %s is too large for any C integer type" % text)


def float_literal(text: str) -> CValue:
    body = text.rstrip("fFlL")
    if text[len(body):].lower() == "f":
        return CValue(_single(float(body)), "float")
    return CValue(float(body), "double")


def common_type(a: CValue, b: CValue) -> str:
    """C's usual arithmetic conversions."""
    if not (a.integer and b.integer):
        return "double" if "double" in (a.ctype, b.ctype) else "float"
    if a.ctype == b.ctype:
        return a.ctype
    (wa, sa), (wb, sb) = INTEGER_TYPES[a.ctype], INTEGER_TYPES[b.ctype]
    if sa == sb:
        return a.ctype if wa > wb else b.ctype
    (su, wu), (ss, ws) = ((a.ctype, wa), (b.ctype, wb)) if not sa else ((b.ctype, wb), (a.ctype, wa))
    if wu >= ws:
        return su
    return ss  # a wider signed type holds every value of the unsigned one


def convert(x: CValue, ctype: str) -> CValue:
    if ctype in FLOAT_TYPES:
        value = float(x.value)
        return CValue(_single(value) if ctype == "float" else value, ctype)
    return CValue(x.value % (1 << INTEGER_TYPES[ctype][0]) if not INTEGER_TYPES[ctype][1]
                  else x.value, ctype)


def binary(op: str, a: CValue, b: CValue) -> CValue:
    what = "%s %s %s" % (a.value, op, b.value)
    if op in ("<<", ">>"):
        return _shift(op, a, b, what)
    if op in ("%", "&", "|", "^") and not (a.integer and b.integer):
        raise ValueError("operator %s needs integers" % op)
    ctype = common_type(a, b)
    x, y = convert(a, ctype).value, convert(b, ctype).value
    if op in ("/", "%") and y == 0:
        raise Undefined("%s: division by zero" % what)
    if ctype in FLOAT_TYPES:
        value = {"+": x + y, "-": x - y, "*": x * y, "/": x / y if y else 0.0}[op]
        return CValue(_single(value) if ctype == "float" else value, ctype)
    if op in ("/", "%"):
        quotient = abs(x) // abs(y) * (1 if (x >= 0) == (y >= 0) else -1)
        value = quotient if op == "/" else x - y * quotient
    else:
        value = {"+": x + y, "-": x - y, "*": x * y, "&": x & y, "|": x | y, "^": x ^ y}[op]
    return integer_result(value, ctype, what)


def _shift(op, a, b, what):
    if not (a.integer and b.integer):
        raise ValueError("operator %s needs integers" % op)
    width, signed = INTEGER_TYPES[a.ctype]
    count = b.value
    if count < 0 or count >= width:
        raise Undefined("%s: shift count %d is not in 0..%d, the width of %s (undefined in C)"
                        % (what, count, width - 1, a.ctype))
    if op == ">>":
        return CValue(a.value >> count, a.ctype)  # GCC: arithmetic shift for negative signed
    if signed and a.value < 0:
        raise Undefined("%s: left shift of a negative value (undefined in C)" % what)
    return integer_result(a.value << count, a.ctype, what)


def unary(op: str, x: CValue) -> CValue:
    if op == "+":
        return x
    if op == "~":
        if not x.integer:
            raise ValueError("operator ~ needs an integer")
        return integer_result(~x.value, x.ctype, "~%s" % x.value)
    if not x.integer:
        return CValue(-x.value, x.ctype)
    return integer_result(-x.value, x.ctype, "-%s" % x.value)


class CExpression:
    """Parse and evaluate one constant expression (see the module docstring); `integer`
    refuses floating literals (the integer flags)."""

    _TOKEN = re.compile(r"\s*(?:(0[xX][0-9a-fA-F]+[uUlL]*|(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?[fFlLuU]*)"
                        r"|(<<|>>|[-+*/%&|^~()]))")
    _BINARY = [("|",), ("^",), ("&",), ("<<", ">>"), ("+", "-"), ("*", "/", "%")]

    def __init__(self, text: str, integer: bool):
        self.integer = integer
        self.tokens = self._tokenize(text)
        self.pos = 0

    def _tokenize(self, text):
        tokens, k = [], 0
        text = text.rstrip()
        while k < len(text):
            match = self._TOKEN.match(text, k)
            if not match or match.end() == k:
                raise ValueError("unexpected '%s'" % text[k:].strip())
            number, operator = match.groups()
            tokens.append(("num", self._number(number)) if number else ("op", operator))
            k = match.end()
        return tokens

    def _number(self, literal) -> CValue:
        if literal[:2].lower() == "0x" or re.fullmatch(r"\d+[uUlL]*", literal):
            return integer_literal(literal)
        if self.integer:
            raise ValueError("floating-point literal %s" % literal)
        return float_literal(literal)

    def evaluate(self) -> CValue:
        if not self.tokens:
            raise ValueError("empty expression")
        value = self._binary(0)
        if self.pos != len(self.tokens):
            raise ValueError("unexpected '%s'" % (self.tokens[self.pos][1],))
        return value

    def _peek(self):
        return self.tokens[self.pos] if self.pos < len(self.tokens) else (None, None)

    def _binary(self, level):
        if level == len(self._BINARY):
            return self._unary()
        left = self._binary(level + 1)
        while True:
            kind, op = self._peek()
            if kind != "op" or op not in self._BINARY[level]:
                return left
            self.pos += 1
            left = binary(op, left, self._binary(level + 1))

    def _unary(self):
        kind, op = self._peek()
        if kind == "op" and op in ("-", "+", "~"):
            self.pos += 1
            return unary(op, self._unary())
        if kind == "op" and op == "(":
            self.pos += 1
            value = self._binary(0)
            if self._peek() != ("op", ")"):
                raise ValueError("missing ')'")
            self.pos += 1
            return value
        if kind == "num":
            self.pos += 1
            return op
        raise ValueError("expected a number")
