"""models/normal_head.py: attention pooling and the unit road-normal head."""

import pytest
import torch

from models.checks import GeometryInputError
from models.geometry import LEVEL_NORMAL
from models.normal_head import AttentionPool2d, NormalHead


def test_normal_head_unit_vectors_and_gradients():
    torch.manual_seed(0)
    head = NormalHead(32)
    x = (10 * torch.randn(3, 32, 5, 7)).requires_grad_()
    n = head(x)
    torch.testing.assert_close(n.norm(dim=1), torch.ones(3))
    n[:, 0].sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    assert head.pool.query.grad is not None and head.fc.weight.grad.abs().sum() > 0
    with pytest.raises(GeometryInputError, match="features"):
        head(torch.rand(3, 16, 5, 7))


def test_fresh_head_outputs_the_level_normal_whatever_the_features():
    torch.manual_seed(1)
    head = NormalHead(16)
    n = head(torch.randn(4, 16, 3, 3))
    torch.testing.assert_close(n, torch.tensor([LEVEL_NORMAL] * 4), atol=0.01, rtol=0)


def test_attention_pool_of_a_constant_map_is_the_projected_value():
    """Constant features: every location gets the same weight and the same value."""
    torch.manual_seed(0)
    pool = AttentionPool2d(8)
    v = torch.randn(2, 8)
    out = pool(v[:, :, None, None].expand(2, 8, 4, 5))
    torch.testing.assert_close(out, pool.value(v), atol=1e-5, rtol=1e-5)


def test_attention_pool_weights_follow_the_query():
    """A location whose key aligns with the query dominates the pooled value."""
    pool = AttentionPool2d(4)
    with torch.no_grad():
        pool.key.weight.copy_(torch.eye(4))
        pool.key.bias.zero_()
        pool.value.weight.copy_(torch.eye(4))
        pool.value.bias.zero_()
        pool.query.copy_(torch.tensor([100.0, 0.0, 0.0, 0.0]))
    x = torch.zeros(1, 4, 1, 3)
    x[0, :, 0, 1] = torch.tensor([1.0, 0.0, 0.0, 2.0])  # high key along the query: dominates
    x[0, :, 0, 2] = torch.tensor([-1.0, 3.0, 0.0, 0.0])
    torch.testing.assert_close(pool(x), x[:, :, 0, 1], atol=1e-4, rtol=0)
