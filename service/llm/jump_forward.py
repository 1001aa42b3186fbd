"""Jump-forward decoding of an answer template on a llama.cpp context.

``TemplateDecoder(llm).decode(template, pending, deadline)`` writes the answer of
``service.llm.template``'s ``template`` after a prompt whose tokens are all in the
context except ``pending`` (the prompt's last token, evaluated here together with the
first literal):

* literal text is fed as one batch (one forward pass, like prompt tokens; on a CPU a
  batch of n tokens costs far less than n generated ones);
* a slot is generated one token per forward pass, greedily (or sampled at
  ``temperature`` > 0) among the tokens the slot allows: ``-`` and single digits for
  an ``Int`` (no leading zero, at most ``max_digits``), tokens made only of
  ``TEXT_CHARS`` for a ``Text`` (at most ``max_chars`` in all), digits that can still
  end inside an ``Int``'s bounds, and the first token of
  the following literal, which ends the slot;
* where only one token is allowed (a digit limit reached, a leading ``0``) it is taken
  without a forward pass, and a chosen token is evaluated only when a later choice needs
  its logits (a slot that ends at its digit limit costs no pass for its end, and the
  answer's last literal none at all);
* the clock is checked before every forward pass: past ``deadline`` (``time.monotonic``)
  it raises ``LLMTimeoutError``.

The token sequence is ``service.llm.template.answer_token_ids``'s, the one the
fine-tuning data is tokenised with.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.llm.base import LLMTimeoutError
from service.llm.template import TEXT_CHARS, Int, Lit, Template, Text, check_template, render


@dataclass(frozen=True)
class Decoded:
    text: str  # the rendered answer (JSON)
    generated_tokens: int  # tokens chosen by a forward pass
    forced_tokens: int  # tokens the template fixed (fed as batches, or taken without a choice)
    #: The first integer slot's first choice among several tokens: (character, probability) of each
    #: allowed one, the softmax of their logits ("" = the slot's end); a judge's verdict digit.
    first_choice: tuple[tuple[str, float], ...] = ()


class TemplateDecoder:
    """Decodes templates on one ``llama_cpp.Llama`` (module docstring). Not thread-safe: one call at a time."""

    def __init__(self, llm: Any, temperature: float = 0.0, seed: int = 0) -> None:
        self._llm = llm
        self._temperature = float(temperature)
        self._rng = np.random.default_rng(seed)
        self._n_vocab = int(llm.n_vocab())
        self._digit_ids = {d: self._single(d) for d in "0123456789"}
        self._minus_id = self._single("-")
        self._digit_of = {t: d for d, t in self._digit_ids.items()}
        text_ids, text_len, text_str = [], [], {}
        for i in range(self._n_vocab):
            try:
                s = llm.detokenize([i]).decode("utf-8")
            except UnicodeDecodeError:
                continue
            if s and all(c in TEXT_CHARS for c in s):
                text_ids.append(i)
                text_len.append(len(s))
                text_str[i] = s
        self._text_ids = np.asarray(text_ids, dtype=np.int64)
        self._text_len = np.asarray(text_len, dtype=np.int64)
        self._text_str = text_str
        self._literals: dict[str, list[int]] = {}

    def _single(self, text: str) -> int:
        ids = self.tokenize(text)
        if len(ids) != 1:
            raise ValueError(f"the model's tokenizer splits {text!r} into {len(ids)} tokens; the template "
                             "decoder needs it to be one")
        return ids[0]

    def tokenize(self, text: str) -> list[int]:
        """Ids of ``text`` without special tokens, as ``answer_token_ids`` needs them."""
        return list(self._llm.tokenize(text.encode("utf-8"), add_bos=False, special=False))

    def _literal(self, text: str) -> list[int]:
        if text not in self._literals:
            self._literals[text] = self.tokenize(text)
        return self._literals[text]

    def _eval(self, tokens: list[int], deadline: float) -> np.ndarray:
        if time.monotonic() > deadline:
            raise LLMTimeoutError("answer not complete within the deadline")
        self._llm.eval(tokens)
        ptr = self._llm._ctx.get_logits_ith(-1)  # the last evaluated token's logits
        return np.ctypeslib.as_array(ptr, shape=(self._n_vocab,))

    def _choose(self, logits: np.ndarray, allowed: np.ndarray) -> int:
        scores = logits[allowed].astype(np.float64)
        if self._temperature <= 0.0:
            return int(allowed[int(np.argmax(scores))])
        p = np.exp((scores - scores.max()) / self._temperature)
        return int(allowed[int(self._rng.choice(len(allowed), p=p / p.sum()))])

    def _distribution(self, logits: np.ndarray, allowed: np.ndarray) -> tuple[tuple[str, float], ...]:
        """(character, probability) of each allowed token of an integer slot (softmax of their logits)."""
        s = logits[allowed].astype(np.float64)
        p = np.exp(s - s.max())
        p /= p.sum()
        return tuple((self._digit_of.get(int(t), "-" if int(t) == self._minus_id else ""), float(q))
                     for t, q in zip(allowed, p))

    def decode(self, template: Template, pending: list[int], deadline: float) -> Decoded:
        check_template(template)
        values: list[int | str] = []
        first: tuple[tuple[str, float], ...] = ()
        pending = list(pending)
        generated = forced = 0
        skip_first = False  # the literal's first token was already chosen as its slot's terminator
        for i, part in enumerate(template):
            if isinstance(part, Lit):
                toks = self._literal(part.text)
                toks = toks[1:] if skip_first else toks
                forced += len(toks)
                pending += toks
                skip_first = False
                continue
            nxt = template[i + 1]
            assert isinstance(nxt, Lit)  # check_template
            end = self._literal(nxt.text)[0]
            logits = self._eval(pending, deadline) if pending else None
            pending = []
            chars: list[str] = []
            feed: list[int] = []  # chosen tokens not evaluated yet: only a choice needs their logits
            while True:
                allowed = self._allowed(part, chars, end)
                if len(allowed) == 1:
                    tok = int(allowed[0])
                    forced += 1
                else:
                    if feed:
                        logits, feed = self._eval(feed, deadline), []
                    if logits is None:
                        raise RuntimeError("template decoder: a slot has no logits to choose from")
                    tok = self._choose(logits, allowed)
                    if not first and isinstance(part, Int):
                        first = self._distribution(logits, allowed)
                    generated += 1
                if tok == end:
                    pending = [*feed, end]
                    break
                chars.append(self._digit_of[tok] if isinstance(part, Int) and tok != self._minus_id
                             else "-" if isinstance(part, Int) else self._text_str[tok])
                feed.append(tok)
            text = "".join(chars)
            values.append(int(text) if isinstance(part, Int) else text)
            skip_first = True
        return Decoded(text=render(template, values), generated_tokens=generated, forced_tokens=forced,
                       first_choice=first)

    def _allowed(self, part: Int | Text, chars: list[str], end: int) -> np.ndarray:
        if isinstance(part, Int):
            prefix = "".join(chars)
            ids = [t for c, t in (*self._digit_ids.items(), ("-", self._minus_id))
                   if (c != "-" or not chars) and part.reachable(prefix + c)]
            if prefix not in ("", "-") and part.admits(int(prefix)):
                ids.append(end)
            if not ids:
                raise RuntimeError(f"template decoder: no integer of {part} starts with {prefix!r}")
            return np.asarray(ids)
        remaining = part.max_chars - sum(len(c) for c in chars)
        text_ids = self._text_ids[self._text_len <= remaining]
        return np.append(text_ids, end)


__all__ = ["Decoded", "TemplateDecoder"]
