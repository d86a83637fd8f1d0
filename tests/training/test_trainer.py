import csv
import json

import pytest
import torch
import yaml
from training_helpers import tiny_model_config, tiny_train_config

from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.config import config_to_dict
from insmapper_ros.training.cli import main as train_main
from insmapper_ros.training.config import load_train_config
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.trainer import NonFiniteLossError, Trainer

pytestmark = pytest.mark.usefixtures('one_thread')


@pytest.fixture(scope='module')
def dataset(bag):
    return BagDataset([bag], tiny_model_config())


def _weights(trainer):
    return {k: v.clone() for k, v in trainer.model.state_dict().items()}


def test_losses_decrease_when_overfitting_one_frame(tmp_path, bag):
    config = tiny_model_config()
    one = BagDataset([bag], config)
    one._index = one._index[:1]  # a single frame
    train = tiny_train_config(max_steps=30, lr=2e-3, warmup_steps=0, photometric=False,
                              checkpoint_every=1000, log_every=1)
    trainer = Trainer(config, train, one, tmp_path / 'run', show_progress=False)
    trainer.train()
    with (tmp_path / 'run' / 'train.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    losses = [float(r['loss']) for r in rows]
    assert len(losses) == 30
    first, last = losses[0], sum(losses[-5:]) / 5
    assert last < 0.6 * first, (first, last)
    for key in ('loss_pts', 'loss_cls'):
        assert sum(float(r[key]) for r in rows[-5:]) / 5 < float(rows[0][key])


def test_resume_continues_exactly(tmp_path, dataset):
    config, train = tiny_model_config(), tiny_train_config(max_steps=6, photometric=True)
    straight = Trainer(config, train, dataset, tmp_path / 'a', show_progress=False)
    result_a = straight.train()
    split = Trainer(config, train, dataset, tmp_path / 'b', show_progress=False)
    assert split.train(stop_at=3).step == 3
    assert (tmp_path / 'b' / 'checkpoints' / 'step_0000003.state.pt').is_file()
    resumed = Trainer(config, train, dataset, tmp_path / 'b', show_progress=False)
    result_b = resumed.train(resume=tmp_path / 'b')
    assert result_a.step == result_b.step == 6
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert result_a.losses == result_b.losses
    # ...and the result is not trivially equal to a fresh model
    fresh = Trainer(config, train, dataset, tmp_path / 'c', show_progress=False)
    assert any(not torch.equal(a[k], v) for k, v in _weights(fresh).items())


def test_non_finite_loss_stops_with_the_loss_dict(tmp_path, dataset):
    trainer = Trainer(tiny_model_config(), tiny_train_config(), dataset, tmp_path / 'r',
                      show_progress=False)
    criterion = trainer.criterion

    def broken(outputs, targets):
        losses = criterion(outputs, targets)
        losses['loss_pts'] = losses['loss_pts'] * float('nan')
        losses['loss'] = losses['loss'] + losses['loss_pts']
        return losses

    trainer.criterion = broken
    with pytest.raises(NonFiniteLossError, match=r"non-finite loss at step 0.*'loss_pts': nan"):
        trainer.train()


def test_run_folder_holds_config_revision_log_and_checkpoints(tmp_path, dataset):
    config, train = tiny_model_config(), tiny_train_config(max_steps=4, checkpoint_every=2)
    trainer = Trainer(config, train, dataset, tmp_path / 'run', show_progress=False)
    trainer.train()
    run = tmp_path / 'run'
    model_config, train_config = load_train_config(run / 'config.yaml')
    assert model_config == config and train_config == train
    meta = json.loads((run / 'run.json').read_text())
    assert meta['code_revision'] and meta['train_frames'] == 3
    with (run / 'train.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r['step']) for r in rows] == [1, 2, 3, 4]
    assert {'lr', 'loss', 'loss_cls', 'loss_pts', 'loss_dir', 'd0.loss_cls',
            'samples_per_s'} <= set(rows[0])
    names = sorted(p.name for p in (run / 'checkpoints').iterdir())
    assert names == ['step_0000002.safetensors', 'step_0000002.state.pt',
                     'step_0000004.safetensors', 'step_0000004.state.pt']
    loaded = load_model(run / 'model.safetensors')
    for key, value in trainer.model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def _write_yaml(path, **train):
    data = {'model': config_to_dict(tiny_model_config()),
            'train': config_to_dict(tiny_train_config(**train))}
    path.write_text(yaml.safe_dump(data))
    return path


def test_cli_trains_resumes_and_reports_errors(tmp_path, bag, capsys):
    config = _write_yaml(tmp_path / 'tiny.yaml', max_steps=4)
    common = ['--config', str(config), '--train', str(bag.parent), '--out',
              str(tmp_path / 'run'), '--no-progress', '--threads', '1']
    assert train_main([*common, '--stop-at', '2']) == 0
    assert not (tmp_path / 'run' / 'model.safetensors').exists()
    assert train_main([*common, '--resume']) == 0
    assert (tmp_path / 'run' / 'model.safetensors').is_file()
    assert 'done: step 4' in capsys.readouterr().out
    assert train_main(['--config', str(config), '--train', str(tmp_path / 'nothing'),
                       '--out', str(tmp_path / 'x'), '--no-progress']) == 1
    assert 'nothing' in capsys.readouterr().err
    assert train_main(['--config', 'no_such_preset', '--train', str(bag), '--out',
                       str(tmp_path / 'y'), '--no-progress']) == 1
    assert 'no_such_preset' in capsys.readouterr().err


def test_aux_bev_segmentation_loss_joins_the_total(tmp_path, bag):
    from insmapper_ros.model.config import AuxConfig

    config = tiny_model_config().replace(aux=AuxConfig(bev_seg_classes=1))
    data = BagDataset([bag], config)
    assert data.sample(0).bev_mask.shape == (1, 12, 6)
    assert data.sample(0).bev_mask.sum() > 0
    trainer = Trainer(config, tiny_train_config(max_steps=2), data, tmp_path / 'r',
                      show_progress=False)
    result = trainer.train()
    assert 0 < result.losses['loss_seg'] < result.losses['loss']
    parts = sum(v for k, v in result.losses.items() if k != 'loss')
    assert result.losses['loss'] == pytest.approx(parts, rel=1e-5)


def test_interrupt_saves_the_state_first(tmp_path, dataset):
    trainer = Trainer(tiny_model_config(), tiny_train_config(max_steps=6, checkpoint_every=100),
                      dataset, tmp_path / 'r', show_progress=False)
    step = trainer.train_step

    def interrupted():
        if trainer.step == 2:
            raise KeyboardInterrupt
        return step()

    trainer.train_step = interrupted
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    assert (tmp_path / 'r' / 'checkpoints' / 'step_0000002.state.pt').is_file()


def test_resume_under_another_input_size_needs_the_flag(tmp_path, bag, dataset):
    from insmapper_ros.errors import CheckpointError
    from insmapper_ros.model.config import InputConfig

    config, train = tiny_model_config(), tiny_train_config(max_steps=4)
    Trainer(config, train, dataset, tmp_path / 'r', show_progress=False).train(stop_at=2)
    other = config.replace(input=InputConfig(height=40, width=72))
    other_set = BagDataset([bag], other)
    trainer = Trainer(other, train, other_set, tmp_path / 'r', show_progress=False)
    with pytest.raises(CheckpointError, match='another model config'):
        trainer.train(resume=tmp_path / 'r')
    trainer = Trainer(other, train, other_set, tmp_path / 'r', show_progress=False)
    assert trainer.train(resume=tmp_path / 'r', allow_config_change=True).step == 4


def test_init_takes_the_weights_but_starts_a_fresh_schedule(tmp_path, bag, dataset):
    from insmapper_ros.errors import CheckpointError
    from insmapper_ros.model.config import InputConfig

    config, train = tiny_model_config(), tiny_train_config(max_steps=3, checkpoint_every=100)
    first = Trainer(config, train, dataset, tmp_path / 'a', show_progress=False)
    first.train()
    checkpoint = tmp_path / 'a' / 'checkpoints' / 'step_0000003.safetensors'
    trained = _weights(first)

    second = Trainer(config, train, dataset, tmp_path / 'b', show_progress=False)
    second.init_weights(checkpoint)
    assert second.step == 0
    assert all(torch.equal(trained[k], v) for k, v in _weights(second).items())
    assert not second.optimizer.state  # fresh AdamW moments
    result = second.train(init=checkpoint)  # through train(): runs all 3 steps of its own
    assert result.step == 3
    run = json.loads((tmp_path / 'b' / 'run.json').read_text())
    assert run['initialised_from'] == str(checkpoint) and run['start_step'] == 0

    other = config.replace(input=InputConfig(height=40, width=72))
    wrong = Trainer(other, train, BagDataset([bag], other), tmp_path / 'c', show_progress=False)
    with pytest.raises(CheckpointError, match='input'):
        wrong.init_weights(checkpoint)


def test_sigterm_to_a_detached_cli_run_saves_the_state(tmp_path, bag):
    """A ``nohup ... &`` trainer (own session, no terminal) stopped by SIGTERM keeps its steps."""
    import signal
    import subprocess
    import sys
    import time

    config = tmp_path / 'train.yaml'
    model = config_to_dict(tiny_model_config())
    config.write_text(yaml.safe_dump({'model': model, 'train': {
        'max_steps': 100000, 'batch_size': 1, 'warmup_steps': 2, 'checkpoint_every': 100000,
        'log_every': 1, 'keep_checkpoints': 0, 'precision': 'fp32'}}))
    out = tmp_path / 'run'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'insmapper_ros.cli', 'train', '--config', str(config),
         '--train', str(bag), '--out', str(out), '--threads', '1', '--no-progress'],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        start_new_session=True, text=True)
    try:
        deadline = time.monotonic() + 120
        csv_path = out / 'train.csv'
        while time.monotonic() < deadline and proc.poll() is None:
            if csv_path.is_file() and len(csv_path.read_text().splitlines()) >= 3:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[0]
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    assert 'interrupted' in output
    states = sorted((out / 'checkpoints').glob('step_*.state.pt'))
    assert states, output
    assert int(states[-1].name[5:12]) >= 2


def test_init_may_add_or_drop_the_aux_modules_only(tmp_path, dataset):
    from insmapper_ros.model.config import AuxConfig

    config, train = tiny_model_config(), tiny_train_config(max_steps=2, checkpoint_every=100)
    plain = Trainer(config, train, dataset, tmp_path / 'a', show_progress=False)
    plain.train()
    checkpoint = tmp_path / 'a' / 'checkpoints' / 'step_0000002.safetensors'
    trained = _weights(plain)

    o2m = config.replace(aux=AuxConfig(one_to_many_groups=2))
    torch.manual_seed(123)
    grown = Trainer(o2m, train, dataset, tmp_path / 'b', show_progress=False)
    fresh_extra = grown.model.state_dict()['one_to_many.instance_embed.weight'].clone()
    grown.init_weights(checkpoint)
    weights = _weights(grown)
    assert all(torch.equal(trained[k], weights[k]) for k in trained)
    assert torch.equal(weights['one_to_many.instance_embed.weight'], fresh_extra)

    grown.save()  # a checkpoint with the extra embeddings back into a plain model
    back = Trainer(config, train, dataset, tmp_path / 'c', show_progress=False)
    back.init_weights(tmp_path / 'b' / 'checkpoints' / 'step_0000000.safetensors')
    assert all(torch.equal(trained[k], v) for k, v in _weights(back).items())
