import pytest
import torch

from insmapper_ros.errors import CheckpointError
from insmapper_ros.model.backbone import ResNet, load_torchvision_weights
from insmapper_ros.model.neck import SingleLevelFPN

# len(torchvision.models.resnetXX().state_dict()) minus the two fc entries
TORCHVISION_KEY_COUNTS = {18: 122 - 2, 50: 320 - 2}


@pytest.mark.parametrize('depth', [18, 50])
def test_state_dict_names_follow_torchvision(depth):
    keys = ResNet(depth).state_dict().keys()
    assert len(keys) == TORCHVISION_KEY_COUNTS[depth]
    assert {'conv1.weight', 'bn1.running_var', 'layer2.0.downsample.0.weight',
            'layer2.0.downsample.1.num_batches_tracked', 'layer4.1.bn2.bias'} <= set(keys)
    if depth == 50:
        assert 'layer4.2.conv3.weight' in keys and 'layer1.0.downsample.0.weight' in keys


def test_c5_shape_and_stride():
    net = ResNet(18).eval()
    with torch.no_grad():
        out = SingleLevelFPN(net.out_channels, 16)(net(torch.randn(2, 3, 64, 96)))
    assert net.out_channels == 512 and out.shape == (2, 16, 2, 3)
    assert ResNet(50).out_channels == 2048


def test_load_torchvision_weights_ignores_fc_and_checks_names():
    src, dst = ResNet(18), ResNet(18)
    state = dict(src.state_dict())
    state['fc.weight'] = torch.zeros(1000, 512)
    state['fc.bias'] = torch.zeros(1000)
    load_torchvision_weights(dst, state)
    torch.testing.assert_close(dst.layer3[1].conv2.weight, src.layer3[1].conv2.weight)
    del state['layer1.0.conv1.weight']
    with pytest.raises(CheckpointError, match='layer1.0.conv1.weight'):
        load_torchvision_weights(dst, state)
    state = dict(src.state_dict())
    state['layer1.0.conv1.weight'] = torch.zeros(64, 64, 1, 1)
    with pytest.raises(CheckpointError, match=r"'layer1.0.conv1.weight' has shape \(64, 64, 1"):
        load_torchvision_weights(dst, state)
