import numpy as np
import torch

from insmapper_ros.model.deformable_attention import DeformableAttention, deformable_sample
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


def test_deformable_sample_equals_explicit_bilinear_loop():
    gen = torch.Generator().manual_seed(0)
    batch, height, width, heads, dims, queries, points = 2, 5, 7, 3, 4, 6, 4
    value = torch.randn(batch, height * width, heads, dims, generator=gen, dtype=torch.float64)
    # include locations outside [0, 1] to exercise the zero padding
    locations = torch.rand(batch, queries, heads, points, 2, generator=gen,
                           dtype=torch.float64) * 1.4 - 0.2
    weights = torch.rand(batch, queries, heads, points, generator=gen, dtype=torch.float64)
    got = deformable_sample(value, (height, width), locations, weights).numpy()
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
