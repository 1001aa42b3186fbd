"""Fine-tuning the local LLM (SmolLM2-135M-Instruct) on the knowledge base (issue 9).

* ``prompts``: the compact prompt variant the tuned model is trained and served with;
* ``data``: training examples (prompt + target function call) from training recordings;
* ``train``: LoRA fine-tuning of the dequantised GGUF base model (transformers + peft);
* ``export``: the LoRA adapter as a GGUF file that llama.cpp applies (``lora_path``);
* ``backend``: the local backend with the adapter and its prompt style;
* ``cli``: ``highwayllm train llm`` / ``highwayllm finetune ...``.

Nothing heavy is imported here: torch, transformers and peft load inside the functions.
"""
