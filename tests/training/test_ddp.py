import socket

import pytest
import torch
import torch.multiprocessing as mp
from training_helpers import ddp_worker, make_bags

pytestmark = pytest.mark.skipif(not torch.distributed.is_available(),
                                reason='torch.distributed is not built in this torch')


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_two_process_gloo_run_gives_identical_weights(tmp_path):
    bag = make_bags(tmp_path / 'worlds', '5:6', poses=4)[0]
    out = tmp_path / 'run'
    out.mkdir()
    context = mp.start_processes(ddp_worker, args=(2, _free_port(), str(bag), str(out)),
                                 nprocs=2, join=False, start_method='spawn')
    # bounded: the processes are killed if they do not finish in time
    for _ in range(240):
        if context.join(timeout=1):
            break
    else:
        for process in context.processes:
            process.kill()
        pytest.fail('DDP run did not finish within 240 s')
    rank0 = torch.load(out / 'rank0.pt', weights_only=True)
    rank1 = torch.load(out / 'rank1.pt', weights_only=True)
    # the ranks saw different frames (DistributedSampler) ...
    assert rank0['indices'] != rank1['indices']
    # ... yet hold the same weights after the all-reduced steps ...
    for key, value in rank0['state'].items():
        assert torch.equal(value, rank1['state'][key]), key
    # ... which moved away from the initial ones
    assert (out / 'checkpoints' / 'step_0000003.safetensors').is_file()
    from training_helpers import tiny_model_config

    from insmapper_ros.model.insmapper import build_model

    torch.manual_seed(0)
    initial = build_model(tiny_model_config()).state_dict()
    assert any(not torch.equal(initial[k], v) for k, v in rank0['state'].items())
