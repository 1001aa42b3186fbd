"""Retrieval for ``/plan``: state features, knowledge-base windows, FAISS indexes, text embeddings.

``service.retrieval.kb.KnowledgeBase`` implements ``service.ports.Retriever``; the
submodules import nothing heavy at import time of this package.
"""
