"""Answer templates and jump-forward decoding on the real local model."""

from __future__ import annotations

import json
import re
import time

import pytest

from service.llm.base import LLMTimeoutError
from service.llm.schema import DM_TEMPLATE, PLAN_DM, dm_values, parse_dm_answer
from service.llm.template import Int, Lit, Text, answer_token_ids, check_template, clean_text, gbnf, render


def test_render_writes_json_and_refuses_values_the_slots_do_not_take() -> None:
    text = render(DM_TEMPLATE, [301, -2, 602, 13, 905, -37, "LLC: left gap ahead 60 m"])
    assert json.loads(text) == {"p": [301, -2, 602, 13, 905, -37], "r": "LLC: left gap ahead 60 m"}
    assert dm_values(text) == [301, -2, 602, 13, 905, -37, "LLC: left gap ahead 60 m"]
    a = parse_dm_answer(text)
    assert a.xs_m == pytest.approx((30.1, 60.2, 90.5)) and a.ys_m == pytest.approx((-0.2, 1.3, -3.7))
    with pytest.raises(ValueError, match="at most 4 digits"):
        render(DM_TEMPLATE, [10000, 0, 0, 0, 0, 0, "x"])
    with pytest.raises(ValueError, match="allowed characters"):
        render(DM_TEMPLATE, [0, 0, 0, 0, 0, 0, 'a "quote"'])
    with pytest.raises(ValueError, match="7 slots"):
        render(DM_TEMPLATE, [0, 0])
    with pytest.raises(ValueError, match="followed by a literal"):
        check_template((Lit("{"), Int(2)))
    assert clean_text('say "hi"\n' + "x" * 80, 10) == "say hixxxx"  # quotes, control characters dropped


def test_the_grammar_accepts_what_render_writes() -> None:
    grammar = gbnf(DM_TEMPLATE)
    assert grammar.startswith('root ::= "{\\"p\\":[" int4 "," int4')
    assert 'int4 ::= "-"? [0-9] [0-9]? [0-9]? [0-9]?' in grammar and "text48 ::=" in grammar
    assert PLAN_DM.grammar == grammar and PLAN_DM.template == DM_TEMPLATE


@pytest.fixture(scope="module")
def llm():  # the base model: the decoder's constraints must hold whatever the model prefers
    from service.llm.config import LLMConfig
    from service.llm.local import default_model_path, load_llama

    model = load_llama(default_model_path(), LLMConfig(n_threads=1))
    yield model
    model.close()


@pytest.mark.llm
def test_jump_forward_decodes_the_template_with_the_tokens_training_uses(llm) -> None:
    from service.llm.jump_forward import TemplateDecoder

    dec = TemplateDecoder(llm)
    prompt = llm.tokenize(b"<|im_start|>user\nLLC. ref 257 -10 519 -19 791 -25.<|im_end|>\n<|im_start|>assistant\n",
                          special=True)
    llm.reset()
    llm.eval(prompt[:-1])
    start = llm.n_tokens
    out = dec.decode(DM_TEMPLATE, [prompt[-1]], time.monotonic() + 60)
    values = dm_values(out.text)  # parses: six integers and a reason
    assert len(values) == 7
    # The tokens in the context are exactly answer_token_ids' (what fine-tuning is trained on),
    # except the tail after the last forward pass: the last literal and, when the reason
    # reached its length limit, its last token (nothing after them needs their logits).
    expected = answer_token_ids(DM_TEMPLATE, values, dec.tokenize)
    held = llm.input_ids[start + 1:llm.n_tokens].tolist()
    assert held == expected[:len(held)] and len(expected) - len(held) <= len(dec.tokenize('"}')) + 1
    assert out.generated_tokens + out.forced_tokens == len(expected)
    assert out.forced_tokens >= len(dec.tokenize('{"p":[')) + len(dec.tokenize('],"r":"')) - 1
    # The first integer's first choice, as a distribution over the characters it allowed: the greedy
    # choice is its likeliest, and the probabilities sum to one.
    chars = dict(out.first_choice)
    assert chars and abs(sum(chars.values()) - 1.0) < 1e-9 and set(chars) <= set("0123456789-")
    assert max(chars, key=lambda c: chars[c]) == str(values[0])[0]


@pytest.mark.llm
def test_slot_limits_hold_and_the_deadline_is_checked(llm) -> None:
    from service.llm.jump_forward import TemplateDecoder

    dec = TemplateDecoder(llm)
    template = (Lit("n="), Int(1), Lit(";n="), Int(2), Lit("; t="), Text(5), Lit("."))
    prompt = llm.tokenize(b"Write n=12345678; n=99999; t=a long sentence.", add_bos=False)
    llm.reset()
    llm.eval(prompt[:-1])
    out = dec.decode(template, [prompt[-1]], time.monotonic() + 60)
    m = re.fullmatch(r"n=(-?\d);n=(-?\d{1,2}); t=(.{0,5})\.", out.text)
    assert m is not None, out.text
    for number in m.group(1, 2):
        assert not re.fullmatch(r"-?0\d+", number)  # no leading zeros (JSON would refuse them)
    with pytest.raises(LLMTimeoutError):
        dec.decode(template, [prompt[-1]], time.monotonic() - 1.0)
    # Bounds: whatever the model prefers, the value lands inside them.
    bounded = (Lit("n="), Int(3, hi=-25), Lit(";m="), Int(2, lo=7), Lit("."))
    out = dec.decode(bounded, [prompt[-1]], time.monotonic() + 60)
    n, m_ = (int(v) for v in re.fullmatch(r"n=(-?\d+);m=(-?\d+)\.", out.text).groups())
    assert -999 <= n <= -25 and 7 <= m_ <= 99, out.text


def test_bounded_integers_know_which_prefixes_can_still_fit() -> None:
    left = Int(4, hi=-6)
    assert left.reachable("-") and left.reachable("-6") and left.reachable("-1")  # -1x fits
    assert not left.reachable("1") and not left.reachable("-0") and not left.reachable("-99999")
    assert left.admits(-6) and not left.admits(-5) and not left.admits(5)
    free = Int(2)
    assert free.reachable("-0") and not free.reachable("05") and not free.reachable("123")
    with pytest.raises(ValueError, match=r"in \[None, -6\]"):
        render((Int(4, hi=-6), Lit(".")), [-5])
