"""Offline tools: what builds the service's artefacts from recordings and episodes.

* ``config``, ``env``, ``dqn``: DQN training on the replay simulator (``highwayllm train dqn``);
* ``evaluate``: closed-loop evaluation of a policy against the baselines (``train evaluate``);
* ``kb_cli``: building and querying the knowledge base (``highwayllm kb build / query``);
* ``finetune``: LoRA fine-tuning of the local LLM, planner and safety judge, and the
  judge's rollout-labelled data (``highwayllm train llm``, ``finetune labels / export``);
* ``dataclass_cli``: dataclass fields as command-line options.

Imports flow ``training -> service, sim -> client``: the service imports nothing of
this package nor of ``sim`` (``tests/test_layering.py``).
"""
