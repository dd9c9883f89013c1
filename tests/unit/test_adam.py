"""tagrl.rl.adam.FusedAdam against torch.optim.Adam(fused=True): the same floats, step by
step, and state dicts that load into each other; a training process never imports
torch._dynamo (why FusedAdam exists)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from tagrl.rl.adam import FusedAdam
from tests.support.configs import cli_sets, REPO, tiny

LR, EPS = 3e-4, 1e-5


def model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Conv2d(2, 3, 3), torch.nn.Flatten(),
                               torch.nn.Linear(3 * 5 * 5, 4), torch.nn.Linear(4, 1))


def backward(net: torch.nn.Module, step: int) -> None:
    """A loss of the step's inputs; from step 2 on, the last layer gets no gradient on odd
    steps (as a parameter without one is left alone by Adam, moments and step count)."""
    g = torch.Generator().manual_seed(step)
    net(torch.randn(6, 2, 7, 7, generator=g)).square().mean().backward()
    if step >= 2 and step % 2:
        for p in net[3].parameters():
            p.grad = None


def train(net: torch.nn.Module, opt, steps: range) -> None:
    for step in steps:
        opt.zero_grad()
        backward(net, step)
        opt.step()


def assert_same(a: torch.nn.Module, b: torch.nn.Module) -> None:
    for (name, x), y in zip(a.named_parameters(), b.parameters(), strict=True):
        assert torch.equal(x, y), name


def test_steps_are_torch_adams_bit_for_bit():
    ours, theirs = model(), model()
    train(ours, FusedAdam(ours.parameters(), lr=LR, eps=EPS), range(7))
    train(theirs, torch.optim.Adam(theirs.parameters(), lr=LR, eps=EPS, fused=True), range(7))
    assert_same(ours, theirs)


@pytest.mark.parametrize("first", ["ours", "torch"])
def test_state_dicts_load_into_each_other(first):
    """Three steps with one optimiser, its state into the other kind, three more: the same
    weights as six steps with torch's, and the same state dict layout and values."""
    make = {"ours": lambda n: FusedAdam(n.parameters(), lr=LR, eps=EPS),
            "torch": lambda n: torch.optim.Adam(n.parameters(), lr=LR, eps=EPS, fused=True)}
    second = "torch" if first == "ours" else "ours"
    net, reference = model(), model()
    opt = make[first](net)
    train(net, opt, range(3))
    resumed = make[second](net)
    resumed.load_state_dict(opt.state_dict())
    train(net, resumed, range(3, 6))
    ref_opt = make["torch"](reference)
    train(reference, ref_opt, range(6))
    assert_same(net, reference)
    ours, theirs = resumed.state_dict(), ref_opt.state_dict()
    assert ours["param_groups"] == theirs["param_groups"]
    assert ours["state"].keys() == theirs["state"].keys()
    for i, s in theirs["state"].items():
        for k, v in s.items():
            assert torch.equal(ours["state"][i][k], v) and ours["state"][i][k].dtype == v.dtype


def test_loaded_state_is_a_copy():
    """Steps after a load leave the loaded dict as it was (the learner's snapshot before an
    update that may be rolled back is such a dict)."""
    net = model()
    opt = FusedAdam(net.parameters(), lr=LR, eps=EPS)
    train(net, opt, range(2))
    saved = opt.state_dict()
    before = {i: {k: v.clone() for k, v in s.items()} for i, s in saved["state"].items()}
    opt.load_state_dict(saved)
    train(net, opt, range(2, 4))
    for i, s in before.items():
        assert all(torch.equal(saved["state"][i][k], v) for k, v in s.items())


def test_state_of_other_parameters_is_refused():
    net = model()
    opt = FusedAdam(net.parameters(), lr=LR, eps=EPS)
    train(net, opt, range(1))
    other = FusedAdam(net[2].parameters(), lr=LR, eps=EPS)
    with pytest.raises(ValueError, match="groups of sizes \\[6\\], not one group of 2"):
        other.load_state_dict(opt.state_dict())
    swapped = opt.state_dict()
    swapped["state"][0], swapped["state"][2] = swapped["state"][2], swapped["state"][0]
    with pytest.raises(ValueError, match="parameter 0: shape \\(4, 75\\), not \\(3, 2, 3, 3\\)"):
        opt.load_state_dict(swapped)


@pytest.mark.slow
def test_training_does_not_import_the_compiler(tmp_path):
    """A whole `tagrl train` run (updates, checkpoints) in a fresh interpreter leaves
    torch._dynamo unimported."""
    sets = cli_sets(*tiny("train.total_env_steps=40"))
    code = ("import sys; from services import cli; "
            f"code = cli.main({['train', '--config', 'configs/smoke.yaml', *sets]!r} "
            "+ ['--set', 'run.out_dir=' + sys.argv[1]]); "
            "print(code, 'torch._dynamo' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.stdout.splitlines()[-1] == "0 False", done.stderr[-2000:]
