"""frozen_graph.freeze: the Static Runtime against the TorchScript interpreter; when it falls back."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
from torch import nn

from toolaware_core.perception import frozen_graph
from toolaware_core.perception.frozen_graph import freeze


class _Net(nn.Module):
    """Ops of the perception graph's kinds: gathers, products, elementwise, reductions, two outputs."""

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.w = nn.Parameter(torch.randn(8, 12, generator=g))
        self.register_buffer("idx", torch.randint(0, 40, (12, 30), generator=g))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cols = x.reshape(-1).index_select(0, self.idx.reshape(-1)).view(self.idx.shape)
        h = torch.relu(torch.mm(self.w, cols)) + y
        return h.amax(0), torch.sigmoid(h.sum(1))


def _inputs(seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(40, generator=g), torch.randn(8, 30, generator=g)


def test_static_runtime_reproduces_the_interpreter_and_owns_no_returned_tensor() -> None:
    net = _Net().eval()
    static, jit = freeze(net, _inputs(0)), freeze(net, _inputs(0), static=False)
    assert static.runtime == "static" and jit.runtime == "jit"
    first = static(*_inputs(1))
    kept = [t.clone() for t in first]
    for seed in (1, 2, 3):
        with torch.no_grad():
            ref = net(*_inputs(seed))
        for got in (static(*_inputs(seed)), jit(*_inputs(seed))):
            for a, b in zip(got, ref, strict=True):
                torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    # later calls (other inputs) did not write into the first call's outputs
    assert all(torch.equal(a, b) for a, b in zip(first, kept, strict=True))


def test_falls_back_to_the_interpreter_where_the_static_runtime_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    net = _Net().eval()

    def broken(_module: object) -> object:
        raise RuntimeError("no out variant")

    monkeypatch.setattr(torch._C, "_jit_to_static_module", broken)
    assert freeze(net, _inputs(0)).runtime == "jit"
    with pytest.raises(RuntimeError, match="Static Runtime could not run this graph: no out variant"):
        freeze(net, _inputs(0), static=True)


def test_falls_back_where_the_static_runtime_disagrees(monkeypatch: pytest.MonkeyPatch) -> None:
    net = _Net().eval()

    def wrong(_module: object) -> object:
        return lambda x, y: (torch.zeros(30), torch.zeros(8))

    monkeypatch.setattr(torch._C, "_jit_to_static_module", wrong)
    g = freeze(net, _inputs(0))
    assert g.runtime == "jit"
    with torch.no_grad():
        torch.testing.assert_close(g(*_inputs(4))[0], net(*_inputs(4))[0])
    with pytest.raises(RuntimeError, match="differ from the interpreter's: output 0"):
        freeze(net, _inputs(0), static=True)
    assert (
        frozen_graph._mismatch((torch.zeros(2),), (torch.zeros(3),))
        == "output 0: (3,) torch.float32 instead of (2,) torch.float32"
    )


def test_refuses_copies() -> None:
    g = freeze(_Net().eval(), _inputs(0))
    with pytest.raises(TypeError, match="cannot be copied"):
        copy.deepcopy(g)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(g)


def test_calls_from_several_threads_get_their_own_results() -> None:
    """Threads calling one frozen graph at once (the studio's control loop beside a request) each get
    their own inputs' outputs, although the Static Runtime's planned buffers are shared."""
    import threading

    net = _Net().eval()
    g = freeze(net, _inputs(0))
    with torch.no_grad():
        want = {s: net(*_inputs(s)) for s in range(8)}
    bad: list[int] = []

    def work(seed: int) -> None:
        for _ in range(50):
            got = g(*_inputs(seed))
            if not all(
                torch.allclose(a, b, atol=1e-6, rtol=1e-5) for a, b in zip(got, want[seed], strict=True)
            ):
                bad.append(seed)

    threads = [threading.Thread(target=work, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert g.runtime == "static" and not bad
