"""
Where the Monte Carlo batches run changes nothing: in process, a local pool, a Dask cluster.

Oracle: the in-process run of the same samples, to the last bit. A fault injected through
:func:`~ssl_omni_sim.studies.montecarlo.run_chunk`'s hook kills a worker process, or raises,
the first time one batch runs (a marker file remembers across processes): the study must
still give the in-process numbers, and fail with one line when it may not retry.
"""

import json
import os
import socket
import time

from conftest import REPORT_CONFIG
import numpy as np
import pytest

from ssl_omni_sim.cli.main import main
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.montecarlo import (draw_samples, parse_variation, run_study,
                                             sample_params, SCHEDULER_TIMEOUT_S, StudyRunError)
from ssl_omni_sim.studies.scenarios import Scenario

OVERRIDES = {'controller.traction_limit': False}
#: A short scenario (0.3 s, 300 control steps): each batch is a fraction of a second.
SHORT = Scenario('short', (0.0, 0.1, 0.2), ((1.0, 0.0, 0.0), (0.0, 0.5, 2.0), (0.0, 0.0, 0.0)),
                 0.3)
#: The batch the faults hit (of 2 modes x 3 batches of 2 robots: lqr's second).
FAULTY_BATCH = 1


class FaultOnce:
    """Kill the process (``exit``) or raise (``raise``) the first time batch ``index`` runs."""

    def __init__(self, folder: str, how: str, index: int = FAULTY_BATCH):
        os.makedirs(folder, exist_ok=True)
        self.marker = os.path.join(folder, f'fault-{index}')
        self.how = how
        self.index = index

    def __call__(self, index: int) -> None:
        """Fault on the first run of batch ``self.index``; leave every other run alone."""
        if index != self.index:
            return
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return                   # already failed once: run normally
        if self.how == 'exit':
            os._exit(17)             # the worker process dies mid-batch
        raise RuntimeError('injected fault')

    @property
    def fired(self) -> bool:
        """Return whether the fault happened."""
        return os.path.exists(self.marker)


class FaultAlways(FaultOnce):
    """Raise every time batch ``index`` runs."""

    def __call__(self, index: int) -> None:
        """Raise on every run of batch ``self.index``."""
        if index == self.index:
            raise RuntimeError('injected fault')


@pytest.fixture(scope='module')
def study():
    """Five sampled robots (mass and inertia), and their figures run in this process."""
    flat, base = load_config(REPORT_CONFIG, OVERRIDES)
    drawn = draw_samples([parse_variation('robot.mass=normal:0.1'),
                          parse_variation('robot.inertia=uniform:0.8:1.2')], base, 5, seed=11)
    samples = sample_params(flat, drawn, OVERRIDES)
    arguments = (base, samples, ['lqr', 'siso'], [SHORT])
    return arguments, run_study(*arguments)


def _assert_identical(expected, actual):
    assert expected.keys() == actual.keys()
    for key, figures in expected.items():
        for name, values in figures.items():
            assert np.array_equal(values, actual[key][name]), (key, name)


@pytest.fixture(scope='module')
def cluster():
    """Yield the scheduler address of a Dask LocalCluster of 2 one-thread worker processes."""
    distributed = pytest.importorskip('distributed')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as local:
        yield local.scheduler_address


def test_a_cluster_gives_the_numbers_of_this_process(study, cluster):
    """Batches of 2 robots on 2 Dask workers: the same figures, bit for bit."""
    arguments, expected = study
    _assert_identical(expected, run_study(*arguments, chunk=2, scheduler=cluster))


def test_a_batch_that_fails_once_on_the_cluster_is_retried(study, cluster, tmp_path):
    """A batch raising on its first run is run again (submit retries): nothing is lost."""
    arguments, expected = study
    fault = FaultOnce(str(tmp_path), 'raise')
    _assert_identical(expected, run_study(*arguments, chunk=2, scheduler=cluster, retries=1,
                                          fault=fault))
    assert fault.fired


def test_a_dead_dask_worker_s_batch_is_run_again(study, cluster, tmp_path):
    """The worker process running a batch dies: Dask runs the batch on another worker."""
    arguments, expected = study
    fault = FaultOnce(str(tmp_path), 'exit')
    _assert_identical(expected, run_study(*arguments, chunk=2, scheduler=cluster, fault=fault))
    assert fault.fired


def test_a_batch_that_keeps_failing_on_the_cluster_ends_with_its_name(study, cluster,
                                                                      tmp_path):
    """Out of retries: one error naming the batch, its failures and the cause."""
    arguments, _ = study
    with pytest.raises(StudyRunError, match=r'batch 1 \(lqr on short, samples 2-3\) failed '
                                            r'2 times on the cluster: RuntimeError: injected'):
        run_study(*arguments, chunk=2, scheduler=cluster, retries=1,
                  fault=FaultAlways(str(tmp_path), 'raise'))


def test_a_local_pool_runs_a_dead_process_s_batch_again(study, tmp_path):
    """2 local processes; one dies in a batch: the pool is rebuilt and the numbers kept."""
    arguments, expected = study
    fault = FaultOnce(str(tmp_path), 'exit')
    _assert_identical(expected, run_study(*arguments, chunk=2, jobs=2, fault=fault))
    assert fault.fired
    with pytest.raises(StudyRunError, match='a worker process died 1 times'):
        run_study(*arguments, chunk=2, jobs=2, retries=0,
                  fault=FaultOnce(str(tmp_path / 'again'), 'exit'))


@pytest.mark.parametrize('kind, message', [
    ('refused', 'no Dask scheduler answered at tcp://127.0.0.1:'),
    ('silent', 'no Dask scheduler answered at tcp://127.0.0.1:'),
    ('malformed', 'is not a Dask scheduler address'),
])
def test_a_scheduler_that_cannot_be_reached_is_exit_code_2(capsys, kind, message):
    """Nothing listening, a port that accepts and never answers, no port: one line, in time."""
    with socket.socket() as server:
        server.bind(('127.0.0.1', 0))
        port = server.getsockname()[1]
        if kind == 'silent':
            server.listen(4)          # the kernel accepts; nothing ever answers
        address = 'tcp://127.0.0.1' if kind == 'malformed' else f'tcp://127.0.0.1:{port}'
        started = time.monotonic()
        code = main(['montecarlo', '--config', REPORT_CONFIG, '--samples', '2',
                     '--scheduler', address])
        elapsed = time.monotonic() - started
    error = capsys.readouterr().err
    assert code == 2
    assert error.count('\n') == 1 and message in error and address in error, error
    assert elapsed < 2 * SCHEDULER_TIMEOUT_S + 3.0


def test_the_command_on_a_cluster_prints_the_numbers_of_this_process(cluster, tmp_path,
                                                                     capsys):
    """``--scheduler`` and ``--jobs 1`` print the same summary, but for the wall time."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('duration: 0.3\nsegments:\n  - {t: 0.0, twist: [1.0, 0.0, 0.0]}\n'
                        '  - {t: 0.1, twist: [0.0, 0.5, 2.0]}\n')
    command = ['montecarlo', '--config', REPORT_CONFIG, '--samples', '4', '--vary',
               'robot.mass=normal:0.1', '--scenarios', str(scenario), '--chunk', '2',
               '--seed', '3', '--json']
    documents = []
    for extra in ([], ['--scheduler', cluster]):
        assert main(command + extra) == 0
        document = json.loads(capsys.readouterr().out)
        document.pop('wall_time_s')
        documents.append(document)
    assert documents[0] == documents[1]
