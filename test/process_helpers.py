"""
Node processes for the tests: start one with a params file, stop it, kill -9 it, read its logs.

A :class:`NodeProcess` is one executable of ``.venv/bin`` (``omni_plant``, ``omni_controller``)
run as a user runs it, ``EXECUTABLE --ros-args --params-file FILE -p NAME:=VALUE ...``, in the
environment of the test (so it inherits the test's ``ROS_DOMAIN_ID``), optionally behind a
prefix such as ``ip netns exec NS``. Its stdout and stderr go to files, never to a pipe, so a
chatty node can never block on a full pipe, and both can be read at any time::

    plant = NodeProcess('omni_plant', config_path('itandroids_ss.yaml'),
                        {'plant.command_timeout': 0.1})
    killed_at = plant.kill()        # SIGKILL, as a crash: returns time.time() of the kill
    assert 'Traceback' not in plant.output()
    plant.stop()                    # SIGINT, then SIGKILL after a timeout; returns the output

:func:`take_all` reads a node's 1 kHz stream in a test without falling behind.
"""

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import pytest
from ssl_omni_control.ros.parameters import DDS_PROFILE_VARIABLES

#: The repository and the folder of the package's console scripts (the running venv's).
ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
BIN = os.path.dirname(sys.executable)


#: The plant of the closed-loop tests of separate processes: at most two steps on one
#: command, then it waits for the next (plant.max_wait_for_command at most, 0.1 s of wall time
#: by default). On a loaded 2-core machine the controller's process is descheduled for tens
#: of ms at times; a plant that ran on meanwhile drove the robot on a stale command for a
#: delay far past the one the LQR is designed for, and the loop rang (odom omega +-26 rad/s).
#: ``ssl_omni run --realtime`` does the same; the README's Reliability section says why.
PACED_PLANT = {'plant.max_steps_per_command': 2}


def discovery_environment(discovery_range: str) -> Dict[str, str]:
    """
    Return the test's environment with ``discovery_range`` and no Fast DDS profile file.

    The test process runs on the profile conftest chose; without the file a node chooses its
    own (``choose_dds_profile``) for ``ROS_AUTOMATIC_DISCOVERY_RANGE=discovery_range``, as a
    user's node would.
    """
    environ = {name: value for name, value in os.environ.items()
               if name not in DDS_PROFILE_VARIABLES}
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    return environ


#: prctl(2) option: a signal for the child when the thread that started it ends.
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    # In the child, before exec (kept across exec, and by ip netns exec): a test process that
    # is killed itself (a timeout, kill -9) leaves no node running on the machine.
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def config_path(name: str) -> str:
    """Return the path of a params file shipped in ``config/``."""
    return os.path.join(ROOT, 'config', name)


def parameter_arguments(parameters: Mapping[str, object]) -> list:
    """Return ``-p name:=value`` arguments; booleans as ``true``/``false``, lists as YAML."""
    arguments = []
    for name, value in parameters.items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, (list, tuple)):
            text = '[' + ', '.join(str(item) for item in value) + ']'
        else:
            text = str(value)
        arguments += ['-p', f'{name}:={text}']
    return arguments


class NodeProcess:
    """One node executable running as a separate process, its output kept in files."""

    def __init__(self, executable: str, params_file: Optional[str] = None,
                 parameters: Mapping[str, object] = (), *, arguments: Sequence[str] = (),
                 prefix: Sequence[str] = (), env: Optional[Mapping[str, str]] = None):
        """
        Start ``executable`` of :data:`BIN` (or a path) now.

        ``arguments`` go between the executable and ``--ros-args`` (a script for the Python
        interpreter, its options); ``prefix`` goes before the command (``('ip', 'netns',
        'exec', 'NS')``: it must exec the command, not fork it, so that :attr:`pid` is the
        node's); ``env`` replaces the environment (default: the test's). The process gets
        SIGKILL if the thread that started it ends first, so start it from the main thread.
        """
        self.name = os.path.basename(arguments[0] if arguments else executable)
        path = executable if os.sep in executable else os.path.join(BIN, executable)
        command = [*prefix, path, *arguments, '--ros-args']
        if params_file is not None:
            command += ['--params-file', params_file]
        command += parameter_arguments(dict(parameters))
        self.command = command
        self._folder = tempfile.mkdtemp(prefix=f'{self.name}_')
        self._stdout_path = os.path.join(self._folder, 'stdout')
        self._stderr_path = os.path.join(self._folder, 'stderr')
        self._final_output: Optional[tuple] = None
        with open(self._stdout_path, 'wb') as stdout, open(self._stderr_path, 'wb') as stderr:
            #: Wall-clock (``time.time()``) and monotonic times of the start.
            self.started_wall = time.time()
            self.started = time.monotonic()
            self._process = subprocess.Popen(command, stdout=stdout, stderr=stderr,
                                             stdin=subprocess.DEVNULL,
                                             env=None if env is None else dict(env),
                                             preexec_fn=_die_with_parent)

    @property
    def pid(self) -> int:
        """Return the process id."""
        return self._process.pid

    @property
    def returncode(self) -> Optional[int]:
        """Return the exit code (negative: the signal), or None while it runs."""
        return self._process.poll()

    def alive(self) -> bool:
        """Return whether the process is still running."""
        return self._process.poll() is None

    def stdout(self) -> str:
        """Return what the process wrote to stdout so far."""
        if self._final_output is not None:
            return self._final_output[0]
        return self._read(self._stdout_path)

    def stderr(self) -> str:
        """Return what the process wrote to stderr so far (the ROS log lines)."""
        if self._final_output is not None:
            return self._final_output[1]
        return self._read(self._stderr_path)

    def output(self) -> str:
        """Return stdout and stderr so far, in that order."""
        return self.stdout() + self.stderr()

    def wait_for_output(self, text: str, timeout: float = 30.0) -> bool:
        """Wait until ``text`` appears in the output or the process ends; return if it did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                break
            time.sleep(0.02)
        return text in self.output()

    def kill(self) -> float:
        """Send SIGKILL (a crash: no clean-up runs), reap it; return ``time.time()`` of it."""
        killed_at = time.time()
        if self.alive():
            self._process.send_signal(signal.SIGKILL)
        self._reap()
        return killed_at

    def stop(self, timeout: float = 10.0) -> str:
        """End the process with SIGINT (SIGKILL after ``timeout`` s); return its output."""
        if self.alive():
            self._process.send_signal(signal.SIGINT)
            try:
                self._process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._process.send_signal(signal.SIGKILL)
        self._reap()
        return self.output()

    def __enter__(self) -> 'NodeProcess':
        """Return the process; it is stopped when the block ends."""
        return self

    def __exit__(self, *_) -> None:
        """Stop the process."""
        self.stop()

    def _reap(self) -> None:
        # Wait for the end, keep the output in memory and remove the files.
        self._process.wait()
        if self._final_output is None:
            self._final_output = (self.stdout(), self.stderr())
            shutil.rmtree(self._folder, ignore_errors=True)

    @staticmethod
    def _read(path: str) -> str:
        with open(path, encoding='utf-8', errors='replace') as stream:
            return stream.read()


class ProcessGroup:
    """
    The processes of a test, any commands: output to files, checked alive, stopped at the end.

    For tests that start helper scripts beside the nodes (a flood publisher, a fuzzer);
    :class:`NodeProcess` is one node with its parameters.
    """

    def __init__(self, folder: str):
        self._folder = folder
        self.processes: Dict[str, subprocess.Popen] = {}
        self._logs = {}

    def start(self, name: str, command: List[str]) -> subprocess.Popen:
        """Start ``command`` in the repository, its output to ``<folder>/<name>.log``."""
        log = self._logs[name] = open(os.path.join(self._folder, f'{name}.log'), 'w+',
                                      encoding='utf-8')
        process = subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL)
        self.processes[name] = process
        return process

    def output(self, name: str) -> str:
        """Return everything process ``name`` has written so far."""
        log = self._logs[name]
        log.flush()
        log.seek(0)
        return log.read()

    def check(self, finite: Tuple[str, ...] = ()) -> None:
        """Fail if a process has exited (one of ``finite`` only if it failed)."""
        for name, process in self.processes.items():
            code = process.poll()
            if code is not None and not (name in finite and code == 0):
                pytest.fail(f'{name} exited with {code}:\n{self.output(name)[-4000:]}')

    def stop(self) -> Dict[str, str]:
        """Terminate every process (SIGKILL after 10 s); return their outputs by name."""
        for process in self.processes.values():
            if process.poll() is None:
                process.terminate()
        for process in self.processes.values():
            try:
                process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        outputs = {name: self.output(name) for name in self.processes}
        for log in self._logs.values():
            log.close()
        return outputs


def take_all(subscription, callback) -> int:
    """
    Take every sample waiting in ``subscription``, pass each to ``callback(msg, info)``.

    For the nodes' 1 kHz streams: rclpy's executor takes one sample per subscription and
    wake-up, a few hundred a second on this loaded 2-core machine, and falls seconds behind;
    this takes a thousand a second for a few percent of a core. The subscription must belong
    to a node that no executor spins (else the executor takes samples too). Returns the count.
    """
    count = 0
    while True:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if taken is None:
            return count
        callback(*taken)
        count += 1
