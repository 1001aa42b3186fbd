"""Knowledge base: build, search, save / load round trip, version checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from client.models import Action
from service.ports import Neighbour, Retriever
from service.retrieval.index import IndexConfig
from service.retrieval.kb import FORMAT_VERSION, KBConfig, KnowledgeBase, KnowledgeBaseFormatError
from service.retrieval.windows import WindowConfig
from training.kb import build_knowledge_base
from training.windows import observation_at

CFG = KBConfig(window=WindowConfig(stride_frames=5))


@pytest.fixture(scope="module")
def kb(synth_rec) -> KnowledgeBase:
    return build_knowledge_base([synth_rec], CFG, progress=False)


def test_is_a_retriever_and_finds_the_state_itself(kb, synth_rec) -> None:
    assert isinstance(kb, Retriever)
    assert kb.plan_step_s == 1.0 and kb.version.startswith(f"kb{FORMAT_VERSION}-")
    obs = observation_at(synth_rec, 1, 200)  # frame 200 is a window (stride 5)
    out = kb.search(kb.features(obs), k=3)
    assert len(out) == 3 and all(isinstance(n, Neighbour) for n in out)
    assert out[0].source == "1/1/200" and out[0].distance == pytest.approx(0.0, abs=1e-5)
    assert [n.distance for n in out] == sorted(n.distance for n in out)
    assert out[0].maneuver is Action.LLC and len(out[0].future_dx_m) == 3
    assert out[0].state["vx_mps"] == pytest.approx(30.0)


def test_maneuver_filter_returns_only_that_maneuver(kb, synth_rec) -> None:
    f = kb.features(observation_at(synth_rec, 2, 100))  # a lane-keeping car
    for action in Action:
        out = kb.search(f, k=3, maneuver=action)
        assert len(out) == 3 and {n.maneuver for n in out} == {action}


def test_save_load_round_trip(kb, synth_rec, tmp_path) -> None:
    path = kb.save(tmp_path / "kb")
    back = KnowledgeBase.load(path)
    assert back.version == kb.version and len(back) == len(kb)
    np.testing.assert_array_equal(back.normaliser.mean, kb.normaliser.mean)
    np.testing.assert_array_equal(back.normaliser.std, kb.normaliser.std)
    obs = observation_at(synth_rec, 3, 150)
    np.testing.assert_array_equal(back.features(obs), kb.features(obs))
    assert back.search(back.features(obs), 3, Action.RLC) == kb.search(kb.features(obs), 3, Action.RLC)
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["counts"] == {a: int(np.sum(kb.meta["maneuver"] == code))
                                  for code, a in enumerate(("LLC", "RLC", "LK"))}
    kb.save(path)  # overwriting a knowledge base is fine


def test_format_version_mismatch_is_refused(kb, tmp_path) -> None:
    path = kb.save(tmp_path / "kb")
    mf = path / "manifest.json"
    m = json.loads(mf.read_text())
    m["format_version"] = FORMAT_VERSION + 1
    mf.write_text(json.dumps(m))
    with pytest.raises(KnowledgeBaseFormatError, match="format version .* rebuild it"):
        KnowledgeBase.load(path)


def test_missing_or_foreign_folder(kb, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="kb build"):
        KnowledgeBase.load(tmp_path / "nothing")
    foreign = tmp_path / "home"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="refusing"):
        kb.save(foreign)
    assert (foreign / "notes.txt").exists()
    path = kb.save(tmp_path / "kb2")
    (path / "meta.npz").unlink()
    with pytest.raises(KnowledgeBaseFormatError, match="meta.npz"):
        KnowledgeBase.load(path)


def test_version_depends_on_config_and_data(kb, synth_rec) -> None:
    other = build_knowledge_base([synth_rec], KBConfig(window=WindowConfig(stride_frames=10)), progress=False)
    again = build_knowledge_base([synth_rec], CFG, progress=False)
    assert other.version != kb.version
    assert again.version == kb.version


def test_index_kind_is_configurable(synth_rec) -> None:
    kb = build_knowledge_base([synth_rec], KBConfig(window=WindowConfig(stride_frames=5),
                                                    index=IndexConfig(kind="hnsw")), progress=False)
    assert kb.indexes.kinds()["all"] == "hnsw"


def test_concurrent_searches_agree_with_sequential_ones(kb, synth_rec) -> None:
    from concurrent.futures import ThreadPoolExecutor

    feats = [kb.features(observation_at(synth_rec, v, f)) for v in (1, 2, 3, 4) for f in (100, 150, 200)]
    expected = [kb.search(f, 3, m) for f in feats for m in (None, Action.LLC)]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda fm: kb.search(fm[0], 3, fm[1]),
                            [(f, m) for f in feats for m in (None, Action.LLC)] * 5))
    assert got == expected * 5


def test_search_refuses_bad_features(kb) -> None:
    with pytest.raises(ValueError, match="shape"):
        kb.search(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        kb.search(np.full(kb.dim, np.nan, dtype=np.float32))
