"""Fine-tuning the local LLM (SmolLM2-135M-Instruct): the planner and the safety judge.

* ``data``: the planner's examples (prompt + target answer) from the knowledge base of
  the training recordings;
* ``judge_data``: lane changes labelled safe / unsafe by counterfactual rollout
  (``sim.labels``) and the judge's examples;
* ``train``: LoRA fine-tuning of the dequantised GGUF base model (transformers + peft);
* ``export``: the LoRA adapter as a GGUF file that llama.cpp applies;
* ``cli``: ``highwayllm train llm`` / ``highwayllm finetune labels / export``.

The service serves the result (``service.llm.tuned``) without importing this package.
Nothing heavy is imported here: torch, transformers and peft load inside the functions.
"""
