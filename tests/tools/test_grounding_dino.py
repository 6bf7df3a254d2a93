"""Grounding DINO backend on a tiny random-config model built here, through the real processor and
post-processing of transformers (no download: the model and tokenizer are written to a temp dir)."""

from __future__ import annotations

import numpy as np
import pytest

transformers = pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

from tools.context import ToolConfig  # noqa: E402
from tools.detection import make_detector  # noqa: E402
from tools.detection.grounding_dino import GroundingDinoDetector  # noqa: E402
from tools.errors import DependencyUnavailable  # noqa: E402

WORDS = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "the", "blue", "box", "drawer", "black", "fire",
         "extinguisher"]


@pytest.fixture(scope="module")
def tiny_model_dir(tmp_path_factory):
    from transformers import (
        BertConfig,
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    try:
        from transformers import GroundingDinoImageProcessorPil as ImageProcessor
    except ImportError:  # pragma: no cover - older transformers
        from transformers import GroundingDinoImageProcessor as ImageProcessor

    d = tmp_path_factory.mktemp("tiny_gdino")
    tok = BertTokenizer(vocab={w: i for i, w in enumerate(WORDS)}, do_lower_case=True)
    proc = GroundingDinoProcessor(image_processor=ImageProcessor(size={"shortest_edge": 64, "longest_edge": 96}),
                                  tokenizer=tok)
    swin = SwinConfig(image_size=64, patch_size=4, embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1],
                      window_size=4, out_features=["stage2", "stage3", "stage4"], out_indices=[2, 3, 4])
    bert = BertConfig(vocab_size=len(WORDS), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=32, max_position_embeddings=64)
    cfg = GroundingDinoConfig(backbone_config=swin, text_config=bert, d_model=32, num_queries=6, encoder_layers=1,
                              decoder_layers=2, encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2,
                              decoder_attention_heads=2, num_feature_levels=3, encoder_n_points=2, decoder_n_points=2,
                              max_text_len=32, use_timm_backbone=False, use_pretrained_backbone=False)
    torch.manual_seed(0)
    GroundingDinoForObjectDetection(cfg).eval().save_pretrained(d)
    proc.save_pretrained(d)
    return d


def test_prompt_format():
    assert GroundingDinoDetector.prompt(["A blue box", "the drawer"]) == "blue box. drawer."


def test_detect_through_real_postprocessing(tiny_model_dir):
    det = make_detector(ToolConfig(detector="grounding_dino", grounding_dino_model=str(tiny_model_dir),
                                   text_threshold=0.0))
    assert isinstance(det, GroundingDinoDetector)
    img = np.random.default_rng(0).integers(0, 255, (85, 128, 3), dtype=np.uint8)
    dets = det.detect(img, ["blue box", "drawer"], threshold=0.0)
    assert len(dets) == 6  # threshold 0 keeps every query of the random model
    for d in dets:
        r0, c0, r1, c1 = d.box
        assert 0 <= r0 <= r1 <= 85 and 0 <= c0 <= c1 <= 128
        assert d.phrase in ("blue box", "drawer")
    assert [d.score for d in dets] == sorted((d.score for d in dets), reverse=True)
    # the threshold is applied by the post-processing: scores above it only, and fewer boxes at a higher one
    mid = float(np.median([d.score for d in dets]))
    some = det.detect(img, ["blue box", "drawer"], threshold=mid)
    assert 0 < len(some) < len(dets) and all(d.score > mid for d in some)
    # the same numbers as calling the processor directly
    inputs = det.processor(images=img, text="blue box. drawer.", return_tensors="pt")
    with torch.no_grad():
        out = det.model(**inputs)
    ref = det.processor.post_process_grounded_object_detection(out, inputs.input_ids, threshold=mid,
                                                               text_threshold=0.0, target_sizes=[(85, 128)])[0]
    assert np.allclose(np.sort(ref["scores"].numpy()), np.sort([d.score for d in some]), atol=1e-6)


def test_missing_checkpoint_is_a_typed_error(tmp_path):
    with pytest.raises(DependencyUnavailable) as e:
        GroundingDinoDetector(str(tmp_path / "nope"))
    assert "offline detector" in str(e.value)
