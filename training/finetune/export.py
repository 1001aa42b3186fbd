"""Write a peft LoRA adapter as a GGUF LoRA adapter that llama.cpp applies (``lora_path``).

The layout follows llama.cpp's ``convert_lora_to_gguf.py`` and its loader
(``llama-adapter.cpp``):

* metadata ``general.architecture`` = the base model's (``llama``),
  ``general.type`` = ``adapter``, ``adapter.type`` = ``lora``,
  ``adapter.lora.alpha`` = alpha (llama.cpp scales the update by alpha / rank);
* for every adapted base tensor ``blk.N.<name>.weight`` two tensors,
  ``blk.N.<name>.weight.lora_a`` with torch shape (r, in) and
  ``blk.N.<name>.weight.lora_b`` with torch shape (out, r) — GGUF dims are reversed,
  so ``a.ne = [in, r]`` and ``b.ne = [r, out]``, which is what the loader checks
  against the base tensor's ``ne = [in, out]``;
* llama.cpp stores ``attn_q`` / ``attn_k`` with rows permuted for its rotary
  embedding (``convert_hf_to_gguf.py``'s ``LlamaModel.permute``), and transformers
  undoes that permutation when it loads the GGUF; the adapter was trained in the HF
  layout, so the rows of ``lora_b`` (the output dimension) of q and k get the same
  permutation before writing (``lora_a`` acts on the input side and is unchanged).
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import TypedDict

import numpy as np

from training.finetune.train import HF_TO_GGUF

log = logging.getLogger(__name__)

_KEY = re.compile(r"layers\.(\d+)\.(?:self_attn|mlp)\.(\w+)\.lora_([AB])\.weight$")


def llama_permute(rows: np.ndarray, n_head: int) -> np.ndarray:
    """llama.cpp's rotary row permutation of a q/k output dimension (convert_hf_to_gguf.py)."""
    shape = rows.shape
    return rows.reshape(n_head, 2, shape[0] // n_head // 2, *shape[1:]).swapaxes(1, 2).reshape(shape)


class BaseInfo(TypedDict):
    """What the export needs to know of the base GGUF."""

    arch: str
    n_head: int
    n_head_kv: int
    tensors: set[str]


def read_base_info(base_gguf: Path) -> BaseInfo:
    """Architecture and head counts of the base GGUF, and its tensor names."""
    import gguf

    r = gguf.GGUFReader(str(base_gguf))

    def field(key: str) -> int | str:
        f = r.fields[key]
        v = f.parts[f.data[0]]
        return bytes(v).decode() if f.types and f.types[0] == gguf.GGUFValueType.STRING else int(v[0])

    arch = str(field("general.architecture"))
    return {"arch": arch, "n_head": int(field(f"{arch}.attention.head_count")),
            "n_head_kv": int(field(f"{arch}.attention.head_count_kv")),
            "tensors": {t.name for t in r.tensors}}


def export_gguf_adapter(adapter_dir: Path | str, out_path: Path | str, base_gguf: Path | None = None,
                        dtype: str = "f16") -> Path:
    """Convert the peft adapter in ``adapter_dir`` to a GGUF LoRA adapter at ``out_path``."""
    import gguf
    from safetensors.numpy import load_file

    from service.llm.local import default_model_path

    adapter_dir, out_path = Path(adapter_dir), Path(out_path)
    cfg_file, weights = adapter_dir / "adapter_config.json", adapter_dir / "adapter_model.safetensors"
    if not cfg_file.is_file() or not weights.is_file():
        raise ValueError(f"{adapter_dir} holds no peft adapter (adapter_config.json + adapter_model.safetensors)")
    if dtype not in ("f16", "f32"):
        raise ValueError(f"dtype must be f16 or f32, got {dtype!r}")
    acfg = json.loads(cfg_file.read_text())
    base_gguf = Path(base_gguf) if base_gguf is not None else default_model_path()
    info = read_base_info(base_gguf)
    state = load_file(str(weights))
    pairs: dict[str, dict[str, np.ndarray]] = {}
    for key, value in state.items():
        m = _KEY.search(key)
        if m is None:
            raise ValueError(f"adapter tensor {key!r} is not a LoRA A/B of a known projection")
        layer, module, ab = int(m.group(1)), m.group(2), m.group(3)
        if module not in HF_TO_GGUF:
            raise ValueError(f"adapter tensor {key!r}: projection {module!r} has no GGUF name")
        pairs.setdefault(f"blk.{layer}.{HF_TO_GGUF[module]}.weight", {})[ab] = value.astype(np.float32)
    np_dtype = np.float16 if dtype == "f16" else np.float32
    writer = gguf.GGUFWriter(str(out_path), str(info["arch"]))
    writer.add_string(gguf.Keys.General.TYPE, gguf.GGUFType.ADAPTER)
    writer.add_string(gguf.Keys.Adapter.TYPE, "lora")
    writer.add_float32(gguf.Keys.Adapter.LORA_ALPHA, float(acfg["lora_alpha"]))
    for name in sorted(pairs):
        if name not in info["tensors"]:
            raise ValueError(f"the base GGUF {base_gguf.name} has no tensor {name!r}")
        ab = pairs[name]
        if set(ab) != {"A", "B"}:
            raise ValueError(f"{name}: LoRA A or B missing")
        a, b = ab["A"], ab["B"]  # (r, in), (out, r)
        if ".attn_q." in name:
            b = llama_permute(b, int(info["n_head"]))
        elif ".attn_k." in name:
            b = llama_permute(b, int(info["n_head_kv"]))
        writer.add_tensor(f"{name}.lora_a", np.ascontiguousarray(a.astype(np_dtype)))
        writer.add_tensor(f"{name}.lora_b", np.ascontiguousarray(b.astype(np_dtype)))
    writer.write_header_to_file()
    writer.write_kv_data_to_file()
    writer.write_tensors_to_file()
    writer.close()
    log.info("wrote GGUF LoRA adapter %s (%d tensors pairs, alpha %s)", out_path, len(pairs), acfg["lora_alpha"])
    return out_path
