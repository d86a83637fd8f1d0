import numpy as np
import pytest
import torch

from insmapper_ros.model.deformable_attention import (
    DeformableAttention,
    deformable_sample,
    deformable_sample_gather,
    deformable_sample_grid,
)
from insmapper_ros.model.gkt import GeometryKernelAttention, gkt_gather, project_points


def _bilinear(value_map: np.ndarray, x_norm: float, y_norm: float) -> np.ndarray:
    """Explicit bilinear sample, zero padding, align_corners=False; value_map (H, W, D)."""
    height, width, _ = value_map.shape
    x = x_norm * width - 0.5
    y = y_norm * height - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    out = np.zeros(value_map.shape[2])
    for dy in (0, 1):
        for dx in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            weight = (1 - abs(x - xi)) * (1 - abs(y - yi))
            if 0 <= xi < width and 0 <= yi < height:
                out += weight * value_map[yi, xi]
    return out


@pytest.mark.parametrize('kernel', [deformable_sample_grid, deformable_sample_gather])
def test_deformable_sample_equals_explicit_bilinear_loop(kernel):
    gen = torch.Generator().manual_seed(0)
    batch, height, width, heads, dims, queries, points = 2, 5, 7, 3, 4, 6, 4
    value = torch.randn(batch, height * width, heads, dims, generator=gen, dtype=torch.float64)
    # include locations outside [0, 1] to exercise the zero padding
    locations = torch.rand(batch, queries, heads, points, 2, generator=gen,
                           dtype=torch.float64) * 1.4 - 0.2
    weights = torch.rand(batch, queries, heads, points, generator=gen, dtype=torch.float64)
    got = kernel(value, (height, width), locations, weights).numpy()
    assert got.shape == (batch, queries, heads * dims)
    value_np = value.numpy().reshape(batch, height, width, heads, dims)
    for b in range(batch):
        for q in range(queries):
            for m in range(heads):
                expected = sum(
                    weights[b, q, m, s].item() * _bilinear(
                        value_np[b, :, :, m], *locations[b, q, m, s].tolist())
                    for s in range(points))
                np.testing.assert_allclose(got[b, q, m * dims:(m + 1) * dims], expected,
                                           rtol=1e-10, atol=1e-12)


def _sample_inputs(dtype: torch.dtype = torch.float32) -> tuple:
    gen = torch.Generator().manual_seed(2)
    value = torch.randn(1, 40 * 80, 4, 32, generator=gen).to(dtype)
    locations = torch.rand(1, 300, 4, 4, 2, generator=gen) * 1.2 - 0.1
    weights = torch.rand(1, 300, 4, 4, generator=gen).softmax(-1).to(dtype)
    return value, (40, 80), locations, weights


def test_gather_kernel_runs_in_float32_under_bf16_autocast():
    # bf16 value / weights in, float32 sums inside, bf16 out: as close to the float32
    # reference as the bf16 rounding of the inputs and of the result allows (sums of at most
    # 16 corner values of |v| < 5: a bf16 rounding is <= 2^-8 relative)
    value, shape, locations, weights = _sample_inputs()
    reference = deformable_sample_grid(value, shape, locations, weights)
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        got = deformable_sample_gather(value.bfloat16(), shape, locations, weights.bfloat16())
    assert got.dtype == torch.bfloat16 and got.shape == reference.shape
    torch.testing.assert_close(got.float(), reference, atol=0.05, rtol=0.02)


def test_dispatch_uses_the_reference_kernel_where_gradients_or_a_trace_need_it():
    value, shape, locations, weights = _sample_inputs()
    value.requires_grad_(True)
    out = deformable_sample(value, shape, locations, weights)
    assert out.grad_fn is not None and 'GridSampler' in _backward_names(out)
    with torch.no_grad():
        fast = deformable_sample(value, shape, locations, weights)
    torch.testing.assert_close(fast, out.detach(), atol=1e-5, rtol=1e-5)
    # a trace (the ONNX exporter's) records grid_sample, which ONNX has, not embedding_bag
    traced = torch.jit.trace(lambda v, loc, w: deformable_sample(v, shape, loc, w),
                             (value.detach(), locations, weights))
    assert 'grid_sampler' in str(traced.graph) and 'embedding_bag' not in str(traced.graph)


def _backward_names(out: torch.Tensor) -> str:
    names, todo = [], [out.grad_fn]
    while todo:
        fn = todo.pop()
        if fn is not None:
            names.append(type(fn).__name__)
            todo.extend(next_fn for next_fn, _ in fn.next_functions)
    return ' '.join(names)


def test_deformable_attention_module_shapes_and_residual():
    attn = DeformableAttention(16, 4, 2, dropout=0.0).eval()
    query = torch.randn(2, 5, 16)
    value = torch.randn(2, 3 * 4, 16)
    ref = torch.rand(2, 5, 2)
    out = attn(query, torch.zeros_like(query), value, (3, 4), ref)
    assert out.shape == (2, 5, 16)
    # with a zero output projection the block is exactly the residual
    torch.nn.init.zeros_(attn.output_proj.weight)
    torch.nn.init.zeros_(attn.output_proj.bias)
    torch.testing.assert_close(attn(query, None, value, (3, 4), ref), query)


def test_gkt_gather_equals_explicit_loop():
    gen = torch.Generator().manual_seed(1)
    cells, heads, dims, queries, kernel = 12, 4, 3, 5, 15
    value = torch.randn(cells, heads, dims, generator=gen, dtype=torch.float64)
    index = torch.randint(0, cells, (queries, heads, kernel), generator=gen)
    weights = torch.rand(queries, heads, kernel, generator=gen, dtype=torch.float64)
    got = gkt_gather(value, index, weights)
    expected = torch.zeros(queries, heads, dims, dtype=torch.float64)
    for q in range(queries):
        for m in range(heads):
            for t in range(kernel):
                expected[q, m] += weights[q, m, t] * value[index[q, m, t], m]
    torch.testing.assert_close(got, expected)


def test_project_points_pixel_and_validity():
    # a camera at the origin looking along base_link x: optical z = base x
    k = torch.tensor([[100.0, 0, 80], [0, 100.0, 45], [0, 0, 1]], dtype=torch.float64)
    optical_from_base = torch.tensor([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]],
                                     dtype=torch.float64)
    viewpad = torch.eye(4, dtype=torch.float64)
    viewpad[:3, :3] = k
    proj = (viewpad @ optical_from_base)[None, None]
    points = torch.tensor([[[10.0, 0.0, 0.0], [10.0, 1.0, -0.5]], [[-10.0, 0.0, 0.0],
                                                                  [10.0, 50.0, 0.0]]],
                          dtype=torch.float64)
    uv_norm, valid = project_points(points, proj, (90, 160))
    torch.testing.assert_close(uv_norm[0, 0, 0, 0], torch.tensor([0.5, 0.5], dtype=torch.float64))
    # y left 1 m at 10 m -> 10 px to the left; z down 0.5 m -> 5 px down
    size = torch.tensor([160.0, 90.0], dtype=torch.float64)
    torch.testing.assert_close(uv_norm[0, 0, 0, 1] * size,
                               torch.tensor([70.0, 50.0], dtype=torch.float64))
    assert valid[0, 0, 0].tolist() == [True, True]
    assert valid[0, 0, 1].tolist() == [False, False]  # behind the camera; far outside the image


def test_gkt_cells_seen_by_no_camera_get_only_the_residual():
    torch.manual_seed(0)
    attn = GeometryKernelAttention(8, 2, (3, 5), dropout=0.0).eval()
    torch.nn.init.normal_(attn.output_proj.bias)
    query = torch.randn(1, 3, 8)
    features = torch.randn(1, 2, 8, 4, 6)
    uv_cells = torch.rand(1, 2, 3, 2, 2) * torch.tensor([6.0, 4.0])
    valid = torch.zeros(1, 2, 3, 2, dtype=torch.bool)
    valid[0, 1, 0] = True  # only query 0 is seen, by camera 1
    out = attn(query, torch.zeros_like(query), features, uv_cells, valid)
    bias = attn.output_proj.bias
    torch.testing.assert_close(out[0, 1:], query[0, 1:] + bias)
    assert not torch.allclose(out[0, 0], query[0, 0] + bias)


def _identity_gkt(dims: int, heads: int, kernel: tuple[int, int]) -> GeometryKernelAttention:
    attn = GeometryKernelAttention(dims, heads, kernel, dropout=0.0).eval()
    with torch.no_grad():
        for lin in (attn.value_proj, attn.output_proj):
            lin.weight.copy_(torch.eye(dims))
            lin.bias.zero_()
    return attn  # attention weights start at zero -> uniform softmax over the kernel


def test_gkt_reads_the_cell_containing_the_projection_and_clamps_the_kernel():
    h, w, dims = 4, 6, 2
    # feature (row, col) = (row, col) so the output tells which cells were read
    rows, cols = torch.meshgrid(torch.arange(h, dtype=torch.float32),
                                torch.arange(w, dtype=torch.float32), indexing='ij')
    features = torch.stack([rows, cols])[None, None]  # (1, 1, 2, h, w)
    uv_cells = torch.tensor([[2.9, 1.2], [0.2, 0.1]]).view(1, 1, 2, 1, 2)  # (col, row)
    valid = torch.ones(1, 1, 2, 1, dtype=torch.bool)
    query = torch.zeros(1, 2, dims)
    single = _identity_gkt(dims, 1, (1, 1))(query, query, features, uv_cells, valid)
    torch.testing.assert_close(single[0], torch.tensor([[1.0, 2.0], [0.0, 0.0]]))
    # a 3x5 kernel at cell (row 0, col 0) averages clamped taps: rows {0,0,1}, cols {0,0,0,1,2}
    kernel = _identity_gkt(dims, 1, (3, 5))(query, query, features, uv_cells, valid)
    torch.testing.assert_close(kernel[0, 1], torch.tensor([1.0 / 3.0, 3.0 / 5.0]))


def test_gkt_feature_cell_uses_the_backbone_stride():
    """176 input rows give 6 feature rows; pixel row 150 lies in cell floor(150 / 32) = 4."""
    from insmapper_ros.model.gkt import GKTViewTransformer

    vt = GKTViewTransformer(8, 16, 2, 2, (-30.0, 30.0, -15.0, 15.0), (0.0, 1.0), (1, 1), 1, 1,
                            2, 1, 0.0)
    captured = {}

    def spy(module, args):
        captured['uv_cells'] = args[3]
    vt.layers[0].cross_attn.register_forward_pre_hook(spy)
    # a projection that maps every point to pixel (u, v) = (100, 150)
    proj = torch.zeros(1, 1, 4, 4)
    proj[0, 0, 0, 3], proj[0, 0, 1, 3], proj[0, 0, 2, 3], proj[0, 0, 3, 3] = 100.0, 150.0, 1, 1
    vt(torch.randn(1, 1, 8, 6, 10), proj, (176, 320))
    cells = torch.floor(captured['uv_cells'][0, 0, 0, 0])
    torch.testing.assert_close(cells, torch.tensor([3.0, 4.0]))


@pytest.mark.parametrize('sampling', ['insmapper', 'maptr'])
def test_gkt_bag_kernel_equals_the_per_camera_loop(sampling):
    # with autograd recording the per-camera loop runs, without it the embedding_bag kernel
    torch.manual_seed(0)
    attn = GeometryKernelAttention(16, 4, (3, 5), dropout=0.0, sampling=sampling).eval()
    torch.nn.init.normal_(attn.attention_weights.weight, std=0.5)
    batch, cams, queries, h, w = 2, 3, 40, 5, 7
    query, pos = torch.randn(batch, queries, 16), torch.randn(batch, queries, 16)
    features = torch.randn(batch, cams, 16, h, w)
    # cells off the map's edge (clamped taps), heads partly invalid
    uv_cells = torch.rand(batch, cams, queries, 4, 2) * torch.tensor([w + 2.0, h + 2.0]) - 1.0
    valid = torch.rand(batch, cams, queries, 4) < 0.2
    reference = attn(query, pos, features, uv_cells, valid)
    assert reference.requires_grad
    with torch.no_grad():
        plan = attn.gather_plan(uv_cells, valid, (h, w))
        fast = attn(query, pos, features, uv_cells, valid, plan)
    assert {0.0, 1.0, 2.0, 3.0} <= set(plan.hits.unique().tolist())  # 0 to 3 cameras per cell
    assert 'bags' in vars(plan) and plan.bags is plan.bags  # built by the kernel, once per plan
    torch.testing.assert_close(fast, reference.detach(), atol=1e-5, rtol=1e-5)
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        low = attn(query, pos, features, uv_cells, valid, plan)
    torch.testing.assert_close(low.float(), reference.detach(), atol=0.1, rtol=0.05)
