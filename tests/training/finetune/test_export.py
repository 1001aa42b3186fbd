"""GGUF LoRA export: llama.cpp's names, shapes, metadata and the q/k row permutation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from training.finetune.export import export_gguf_adapter, llama_permute


def _reverse_permute(w: np.ndarray, n_head: int) -> np.ndarray:
    """transformers' inverse (modeling_gguf_pytorch_utils.LlamaTensorProcessor)."""
    dim = w.shape[0] // n_head // 2
    return w.reshape(n_head, dim, 2, *w.shape[1:]).swapaxes(2, 1).reshape(w.shape)


def test_permutation_inverts_transformers_reverse_permute() -> None:
    rng = np.random.default_rng(0)
    for n_head, rows in ((9, 576), (3, 192)):
        w = rng.normal(size=(rows, 5))
        assert np.array_equal(llama_permute(_reverse_permute(w, n_head), n_head), w)
        assert not np.array_equal(llama_permute(w, n_head), w)


def _fake_adapter(path, layers=(28, 29), r=4, alpha=8.0) -> dict[str, np.ndarray]:
    from safetensors.numpy import save_file

    dims = {"q_proj": (576, 576), "k_proj": (576, 192), "v_proj": (576, 192), "o_proj": (576, 576),
            "gate_proj": (576, 1536), "up_proj": (576, 1536), "down_proj": (1536, 576)}
    rng = np.random.default_rng(1)
    state = {}
    for layer in layers:
        for mod, (d_in, d_out) in dims.items():
            part = "self_attn" if mod.endswith(("q_proj", "k_proj", "v_proj", "o_proj")) else "mlp"
            key = f"base_model.model.model.layers.{layer}.{part}.{mod}"
            state[f"{key}.lora_A.weight"] = rng.normal(size=(r, d_in)).astype(np.float32)
            state[f"{key}.lora_B.weight"] = rng.normal(size=(d_out, r)).astype(np.float32)
    path.mkdir(parents=True, exist_ok=True)
    save_file(state, str(path / "adapter_model.safetensors"))
    (path / "adapter_config.json").write_text(json.dumps({"lora_alpha": alpha, "r": r}))
    return state


@pytest.mark.llm
def test_export_layout(tmp_path) -> None:
    import gguf

    state = _fake_adapter(tmp_path / "peft")
    out = export_gguf_adapter(tmp_path / "peft", tmp_path / "a.gguf", dtype="f32")
    r = gguf.GGUFReader(str(out))

    def s(key: str) -> str:
        f = r.fields[key]
        return bytes(f.parts[f.data[0]]).decode()

    assert s("general.type") == "adapter" and s("adapter.type") == "lora" and s("general.architecture") == "llama"
    assert float(r.fields["adapter.lora.alpha"].parts[-1][0]) == 8.0
    tensors = {t.name: t for t in r.tensors}
    assert len(tensors) == 2 * 7 * 2
    a = tensors["blk.29.ffn_down.weight.lora_a"]
    b = tensors["blk.29.ffn_down.weight.lora_b"]
    assert list(a.shape) == [1536, 4] and list(b.shape) == [4, 576]  # ne: [in, r], [r, out]
    src = "base_model.model.model.layers.29"
    np.testing.assert_array_equal(np.asarray(a.data).reshape(4, 1536), state[f"{src}.mlp.down_proj.lora_A.weight"])
    q_b = np.asarray(tensors["blk.28.attn_q.weight.lora_b"].data).reshape(576, 4)
    layer = "base_model.model.model.layers.28.self_attn"
    np.testing.assert_array_equal(q_b, llama_permute(state[f"{layer}.q_proj.lora_B.weight"], 9))
    k_b = np.asarray(tensors["blk.28.attn_k.weight.lora_b"].data).reshape(192, 4)
    np.testing.assert_array_equal(k_b, llama_permute(state[f"{layer}.k_proj.lora_B.weight"], 3))


def test_export_refuses_a_folder_without_adapter(tmp_path) -> None:
    with pytest.raises(ValueError, match="no peft adapter"):
        export_gguf_adapter(tmp_path, tmp_path / "a.gguf")


def test_cli_train_llm_joins_the_train_group_and_export_runs(tmp_path, capsys) -> None:
    from highwayllm.cli import build_parser, main

    args = build_parser().parse_args(["train", "llm", "--steps", "3", "--plan-per-maneuver", "2",
                                      "--prompt-style", "paper", "--no-bf16", "--seed", "7"])
    assert (args.steps, args.plan_per_maneuver, args.prompt_style, args.bf16, args.seed) == (3, 2, "paper", False, 7)
    build_parser().parse_args(["train", "evaluate"])  # the policy commands of the group still parse
    _fake_adapter(tmp_path / "peft", layers=(29,))
    assert main(["finetune", "export", str(tmp_path / "peft"), "--out", str(tmp_path / "x.gguf")]) == 0
    assert "x.gguf" in capsys.readouterr().out and (tmp_path / "x.gguf").stat().st_size > 0
    assert main(["finetune", "export", str(tmp_path / "nothing"), "--out", str(tmp_path / "y.gguf")]) == 2
