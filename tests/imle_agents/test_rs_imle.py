import torch

from imle_agents.imle import LatentCache, rs_imle_loss, rs_imle_loss_reference
from imle_agents.nets import ConditionalUnet1D, MlpGenerator


def grads(model):
    return [p.grad.clone() for p in model.parameters()]


def test_efficient_loss_matches_backprop_through_all_candidates():
    torch.manual_seed(0)
    for gen in (MlpGenerator(2, 3, horizon=4, hidden=(16,)),
                ConditionalUnet1D(2, 3, down_dims=(8, 16), n_groups=4)):
        cond = torch.randn(5, 3, requires_grad=True)
        targets = torch.randn(5, 4, 2)
        torch.manual_seed(1)
        fast = rs_imle_loss(gen, cond, targets, n_samples=6, epsilon=0.03)
        fast.backward()
        fast_grads, fast_cond = grads(gen), cond.grad.clone()
        gen.zero_grad()
        cond.grad = None
        torch.manual_seed(1)  # the same latents as the efficient pass drew
        z = torch.randn(5, 6, 4, 2)
        slow = rs_imle_loss_reference(gen, cond, targets, z, epsilon=0.03)
        slow.backward()
        torch.testing.assert_close(fast, slow)
        for a, b in zip(fast_grads, grads(gen)):
            torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-4)
        torch.testing.assert_close(fast_cond, cond.grad, atol=1e-6, rtol=1e-4)


def test_rejection_skips_close_candidates_and_empty_batches():
    class Constant(torch.nn.Module):  # every candidate is the chunk ``value``
        def __init__(self, value):
            super().__init__()
            self.value = value
            self.w = torch.nn.Parameter(torch.ones(()))

        def forward(self, z, cond):
            return self.w * self.value.expand(len(z), -1, -1) + 0 * z

    targets = torch.zeros(3, 2, 1)
    near = Constant(torch.full((1, 2, 1), 0.01))  # distance 0.014 < epsilon: all rejected
    assert rs_imle_loss(near, torch.zeros(3, 1), targets, n_samples=4, epsilon=0.03) is None
    far = Constant(torch.full((1, 2, 1), 1.0))  # distance sqrt(2), plain (not squared) L2
    loss = rs_imle_loss(far, torch.zeros(3, 1), targets, n_samples=4, epsilon=0.03)
    torch.testing.assert_close(loss, torch.tensor(2.0).sqrt())


class Recorder(torch.nn.Module):
    """A generator whose chunk is ``shift + z`` and that records the latents it is run on."""

    def __init__(self, shift: float = 0.0):
        super().__init__()
        self.shift = torch.nn.Parameter(torch.tensor(shift))
        self.calls: list[torch.Tensor] = []

    def forward(self, z, cond):
        self.calls.append(z.detach().clone())
        return z + self.shift


def test_latent_cache_reuses_a_selected_latent_for_its_visits_then_draws_again():
    torch.manual_seed(0)
    gen, targets = Recorder(), torch.full((4, 2, 1), 3.0)
    cache = LatentCache(10, (2, 1), reuse=3)
    rows = [7, 2, 5, 0]
    rs_imle_loss(gen, torch.zeros(4, 1), targets, n_samples=5, cache=cache, indices=rows)
    assert [len(c) for c in gen.calls] == [20, 4]  # candidates, then the selected ones
    selected = gen.calls[1]
    torch.testing.assert_close(cache.z[rows], selected)
    for _ in range(2):  # the next two visits reuse them: no candidates drawn
        gen.calls.clear()
        rs_imle_loss(gen, torch.zeros(4, 1), targets, n_samples=5, cache=cache, indices=rows)
        assert len(gen.calls) == 1
        torch.testing.assert_close(gen.calls[0], selected)
    assert cache.uses_left[rows].tolist() == [0, 0, 0, 0]
    gen.calls.clear()
    rs_imle_loss(gen, torch.zeros(4, 1), targets, n_samples=5, cache=cache, indices=rows)
    assert [len(c) for c in gen.calls] == [20, 4]  # used up: fresh candidates
    assert cache.uses_left[[1, 3]].tolist() == [0, 0]  # windows never visited hold nothing


def test_a_reused_latent_that_came_within_epsilon_is_rejected_and_redrawn():
    torch.manual_seed(0)
    gen, targets = Recorder(), torch.zeros(2, 2, 1)
    cache = LatentCache(2, (2, 1), reuse=4)
    rs_imle_loss(gen, torch.zeros(2, 1), targets, n_samples=3, cache=cache, indices=[0, 1])
    cache.z[0] = 0.0  # window 0's chunk now equals its target: distance 0 < epsilon
    loss = rs_imle_loss(gen, torch.zeros(2, 1), targets, n_samples=3, cache=cache,
                        indices=[0, 1])
    torch.testing.assert_close(loss, cache.z[1].flatten().norm())  # window 1 alone counts
    assert cache.uses_left.tolist() == [0, 2]
