"""Answer templates: an answer format as fixed text and typed slots, for jump-forward decoding.

A template is a sequence of parts:

* ``Lit``: text the format fixes (keys, brackets, separators);
* ``Int``: a JSON integer of at most ``max_digits`` digits, optionally negative, optionally
  bounded to [``lo``, ``hi``] (a format can carry part of what validation checks);
* ``Text``: a string body of at most ``max_chars`` characters from ``TEXT_CHARS``
  (no quotes or backslashes, so it never needs escaping).

The local backend decodes a template token by token (``service.llm.jump_forward``):
literal text is fed to the model as one batch, like prompt tokens, and only the slots
are generated, each masked to the tokens the slot allows; a slot ends when the model
picks the first token of the literal that follows it.  Generated tokens cost 2-7x
prompt tokens on a CPU, so every forced token fed as a batch is time saved.

The token sequence of an answer is defined here once (``answer_token_ids``) and used
by the decoder and by the fine-tuning data alike, so the model is trained on exactly
the tokens it sees when it answers: each literal tokenised on its own, an integer one
token per character, a text slot tokenised on its own.

``render`` writes the answer as JSON text, what every backend returns and
``service.llm.schema`` parses; ``gbnf`` is the same format as a llama.cpp grammar.
"""

from __future__ import annotations

import string
from collections.abc import Callable, Sequence
from dataclasses import dataclass

#: Characters a ``Text`` slot may contain.
TEXT_CHARS = frozenset(string.ascii_letters + string.digits + " ,.:;!?()%/+=<>'-")


@dataclass(frozen=True)
class Lit:
    text: str

    def __post_init__(self) -> None:
        if not self.text:
            raise ValueError("a template literal must not be empty")


@dataclass(frozen=True)
class Int:
    """An integer of at most ``max_digits`` digits, within [``lo``, ``hi``] when they are set."""

    max_digits: int = 3
    lo: int | None = None
    hi: int | None = None

    def admits(self, value: int) -> bool:
        return (len(str(abs(value))) <= self.max_digits and (self.lo is None or value >= self.lo)
                and (self.hi is None or value <= self.hi))

    def reachable(self, prefix: str) -> bool:
        """Whether some integer this slot admits starts with ``prefix`` ("", "-", "-1", "12", ...)."""
        negative = prefix.startswith("-")
        digits = prefix[1:] if negative else prefix
        if len(digits) > self.max_digits or (len(digits) > 1 and digits[0] == "0"):
            return False
        lo = -(10 ** self.max_digits) + 1 if self.lo is None else self.lo
        hi = 10 ** self.max_digits - 1 if self.hi is None else self.hi
        if not digits:  # any magnitude still possible: is there an admitted value of that sign?
            return lo <= -1 if negative else hi >= 0
        v = int(digits)
        for extra in range(self.max_digits - len(digits) + 1):
            if v == 0 and extra:
                break  # no digits after a leading 0
            low, high = v * 10 ** extra, v * 10 ** extra + (10 ** extra - 1)
            if negative:
                low, high = -high, -low
            if low <= hi and high >= lo:
                return True
        return False


@dataclass(frozen=True)
class Text:
    max_chars: int = 48


Part = Lit | Int | Text
Template = tuple[Part, ...]
Value = int | str


def check_template(template: Template) -> None:
    """ValueError unless every slot is followed by a literal (its terminator)."""
    for i, part in enumerate(template):
        if isinstance(part, Int | Text) and not (i + 1 < len(template) and isinstance(template[i + 1], Lit)):
            raise ValueError(f"template slot {i} ({part}) must be followed by a literal")


def slots(template: Template) -> list[Int | Text]:
    return [p for p in template if isinstance(p, Int | Text)]


def clean_text(text: str, max_chars: int) -> str:
    """``text`` reduced to what a ``Text`` slot accepts: allowed characters, at most ``max_chars``."""
    return "".join(c for c in text if c in TEXT_CHARS)[:max_chars].rstrip()


def _check_value(part: Int | Text, value: Value) -> str:
    if isinstance(part, Int):
        if isinstance(value, bool) or not isinstance(value, int) or not part.admits(value):
            raise ValueError(f"template value {value!r} is not an integer of at most {part.max_digits} digits"
                             + (f" in [{part.lo}, {part.hi}]" if part.lo is not None or part.hi is not None else ""))
        return str(value)
    if not isinstance(value, str) or clean_text(value, part.max_chars) != value:
        raise ValueError(f"template value {value!r} is not a text of at most {part.max_chars} allowed characters")
    return value


def render(template: Template, values: Sequence[Value]) -> str:
    """The answer text: literals and slot values in order; ValueError on a value the slot refuses."""
    values = list(values)
    if len(values) != len(slots(template)):
        raise ValueError(f"template has {len(slots(template))} slots, got {len(values)} values")
    out, it = [], iter(values)
    for part in template:
        out.append(part.text if isinstance(part, Lit) else _check_value(part, next(it)))
    return "".join(out)


def answer_token_ids(template: Template, values: Sequence[Value], tokenize: Callable[[str], list[int]]) -> list[int]:
    """The answer's tokens as the jump-forward decoder produces them (module docstring).

    ``tokenize(text)`` returns the ids of ``text`` without special tokens.
    """
    render(template, values)  # validates the values
    ids: list[int] = []
    it = iter(values)
    for part in template:
        if isinstance(part, Lit):
            ids += tokenize(part.text)
        elif isinstance(part, Int):
            ids += [t for ch in str(next(it)) for t in tokenize(ch)]
        else:
            text = str(next(it))
            ids += tokenize(text) if text else []
    return ids


def _gbnf_literal(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def gbnf(template: Template) -> str:
    """The template as a GBNF grammar (for llama.cpp's grammar-constrained sampling)."""
    rules, body = {}, []
    for part in template:
        if isinstance(part, Lit):
            body.append(_gbnf_literal(part.text))
        elif isinstance(part, Int):
            # The grammar carries a bound's sign only (lo > 0: no "-"; hi < 0: "-"); magnitudes are
            # enforced by the jump-forward decoder.
            sign = '"-" ' if part.hi is not None and part.hi < 0 else "" if part.lo is not None and part.lo >= 0 \
                else '"-"? '
            name = f"int{part.max_digits}" + ("n" if sign == '"-" ' else "p" if not sign else "")
            rules[name] = f'{name} ::= {sign}[0-9]' + " [0-9]?" * (part.max_digits - 1)
            body.append(name)
        else:
            name = f"text{part.max_chars}"
            chars = "".join(sorted(TEXT_CHARS)).replace("\\", "\\\\").replace("-", "\\-").replace("]", "\\]")
            rules[name] = f"{name} ::= [{chars}]{{0,{part.max_chars}}}"
            body.append(name)
    return "root ::= " + " ".join(body) + "\n" + "\n".join(rules.values()) + "\n"
