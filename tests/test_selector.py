"""The FTD models, the offline store and `ftd pretrain-selector`."""

import json
import shutil

import numpy as np
import pytest
import torch
from conftest import run_ftd

from ftd_pipeline.data.offline import OfflineStore, build_store, split_episodes
from ftd_pipeline.errors import FtdError
from ftd_pipeline.models.ftd import FTDModel, ModelConfig
from ftd_pipeline.models.selector import AttentionSelector
from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset
from ftd_pipeline.train.pretrain import PretrainConfig, load_checkpoint, pretrain


def random_inputs(b=2, s=3, k=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(b, s, 3, 84, 84, generator=g)
    masks = torch.rand(b, s, k, 84, 84, generator=g) > 0.7
    valid = torch.zeros(b, s, k, dtype=torch.bool)
    valid[..., : k // 2 + 1] = True
    masks &= valid[..., None, None]
    return frames, masks, valid


@pytest.mark.parametrize("encoder", ["faithful", "pooled"])
@pytest.mark.parametrize("k", [1, 4, 9, 12])
def test_selector_shapes_and_masking(encoder, k):
    selector = AttentionSelector(token_encoder=encoder)
    frames, masks, valid = random_inputs(k=k)
    selected, attention = selector(frames, masks, valid)
    assert selected.shape == frames.shape and attention.shape == (2, 3, k)
    assert torch.all(attention[~valid] == 0), "empty slots get zero attention"
    torch.testing.assert_close(attention.sum(-1), torch.ones(2, 3))
    # The selected frame is the attention-weighted sum of the segments' pixels.
    expected = (attention[..., None, None, None] * (frames[:, :, None] * masks[:, :, :, None])).sum(2)
    torch.testing.assert_close(selected, expected)


@pytest.mark.parametrize("loss", ["reward", "dynamic"])
def test_gradient_reaches_the_selector_from_each_loss(loss):
    model = FTDModel(ModelConfig(action_dim=6, token_encoder="pooled", encoder_layers=4))
    frames, masks, valid = random_inputs()
    batch = {"frames": frames, "masks": masks, "valid": valid, "next_frames": frames.flip(0), "next_masks": masks.flip(0),
             "next_valid": valid.flip(0), "action": torch.rand(2, 6) * 2 - 1, "reward": torch.rand(2)}
    model.losses(batch)[loss].backward()
    for name in ("query", "key"):
        grad = getattr(model.selector, name).weight.grad
        assert grad is not None and grad.abs().sum() > 0, f"no gradient from L_{loss} to the selector's {name}"
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.selector.tokens.parameters())


def tiny_store(lengths=(4, 3, 5)):
    n = sum(lengths)
    episode = np.concatenate([np.full(l, e, np.int32) for e, l in enumerate(lengths)])
    start = np.concatenate([np.full(l, s, np.int64) for l, s in zip(lengths, np.cumsum((0,) + lengths[:-1]))])
    return OfflineStore(
        frames=np.arange(n, dtype=np.uint8)[:, None, None, None] * np.ones((1, 84, 84, 3), np.uint8),
        masks=np.zeros((n, 9, 882), np.uint8), valid=np.ones((n, 9), bool), actions=np.zeros((n, 6), np.float32),
        rewards=np.arange(n, dtype=np.float32), episode=episode, start=start, agent=np.zeros((n, 882), np.uint8))


def test_frame_stacks_and_transitions_never_cross_episodes():
    store = tiny_store()
    t = store.transitions()
    assert t.tolist() == [0, 1, 2, 4, 5, 7, 8, 9, 10]  # no t whose t+1 is another episode
    stacks = store.stack(t)
    next_stacks = store.stack(t + 1)
    for row in np.concatenate([stacks, next_stacks]):
        assert len(set(store.episode[row])) == 1
    assert store.stack(np.array([4]))[0].tolist() == [4, 4, 4]  # episode start: repeat the first frame
    assert store.stack(np.array([6]))[0].tolist() == [4, 5, 6]
    batch = store.batch(np.array([5]))
    assert batch["frames"][0, :, 0, 0, 0].mul(255).round().tolist() == [4, 4, 5]
    assert batch["next_frames"][0, :, 0, 0, 0].mul(255).round().tolist() == [4, 5, 6]
    assert split_episodes([0, 1, 2, 3, 4], 0.2) == ([0, 1, 2, 3], [4])


@pytest.fixture(scope="module")
def segmented(walker_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("pretrain") / "walker"
    shutil.copytree(walker_dataset, root)
    segment_dataset(root, SegmenterSpec(backend="oracle"), quiet=True)
    return root


def test_store_is_compact_and_matches_the_cache(segmented):
    store = build_store(segmented, "oracle", quiet=True)
    assert len(store.frames) == 40 and store.masks.shape == (40, 9, 882)
    ftd_layout = 30 * 84 * 84
    assert ftd_layout / store.training_bytes_per_step() >= 7
    masks = store.unpack_masks(np.arange(40))
    assert (masks.any(axis=(2, 3)) == store.valid).all()


def small_config(root, out, **kw):
    base = dict(root=str(root), out=str(out), steps=6, backend="oracle", preset="cpu", batch_size=8,
                eval_every=3, save_every=3, quiet=True, model={"encoder_layers": 4, "hidden_dim": 64})
    return PretrainConfig(**{**base, **kw})


def test_resume_continues_the_step_count_and_round_trips(segmented, tmp_path):
    out = tmp_path / "selector.pt"
    first = pretrain(small_config(segmented, out, steps=3))
    assert first["steps"] == 3
    payload = load_checkpoint(out)
    assert payload["step"] == 3 and payload["fingerprint"]["backend"] == "oracle"
    assert payload["config"]["token_encoder"] == "pooled" and payload["model_config"]["k"] == 9
    model = FTDModel(ModelConfig(**payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    for key, value in model.state_dict().items():
        assert torch.equal(value, payload["state_dict"][key])
    with pytest.raises(FtdError, match="--resume"):
        pretrain(small_config(segmented, out, steps=6))
    second = pretrain(small_config(segmented, out, steps=6, resume=True))
    assert second["steps"] == 6 and [h["step"] for h in second["history"]] == [3, 6]
    metrics = json.loads((tmp_path / "selector" / "metrics.json").read_text())
    focus = metrics["validation_focus"]
    assert 0 <= focus["attention_weighted_purity"] <= 1 and "uniform_weighted_purity" in focus
    assert (tmp_path / "selector" / "losses.png").stat().st_size > 1000


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(segmented, tmp_path):
    out = tmp_path / "selector.pt"
    pretrain(small_config(segmented, out, steps=3))
    good = out.read_bytes()
    with pytest.raises(FtdError, match="loss became"):
        pretrain(small_config(segmented, out, steps=30, lr=1e30, resume=True))
    assert out.read_bytes() == good


def test_bad_input(segmented, tmp_path, walker_dataset):
    def one_line(result, *words):
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and all(w in lines[0] for w in words), result.stderr

    one_line(run_ftd("pretrain-selector", walker_dataset, "--out", tmp_path / "s.pt", "--backend", "felzenszwalb"),
             "ftd segment")
    out = tmp_path / "sel.pt"
    pretrain(small_config(segmented, out, steps=2))
    other = tmp_path / "cartpole"
    from ftd_pipeline.data.collect import CollectConfig, collect

    collect(CollectConfig(task="cartpole_swingup", out=other, episodes=1, steps=5, quiet=True))
    segment_dataset(other, SegmenterSpec(backend="oracle"), quiet=True)
    one_line(run_ftd("show", other, "--checkpoint", out, "--out", tmp_path / "a.png"), "walker_walk", "cartpole")
    one_line(run_ftd("show", segmented, "--checkpoint", tmp_path / "missing.pt"), "does not exist")


def test_attention_picture(segmented, tmp_path):
    out = tmp_path / "sel.pt"
    pretrain(small_config(segmented, out, steps=2))
    result = run_ftd("show", segmented, "--checkpoint", out, "--frames", 3, "--out", tmp_path / "att.png")
    assert result.returncode == 0, result.stderr
    import cv2

    assert cv2.imread(str(tmp_path / "att.png")).shape[1] > 11 * 84 * 2
