"""HighwayLLM planning service: FastAPI app, DQN policy, retrieval, LLM layer, safety."""
