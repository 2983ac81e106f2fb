"""``ssl_omni run --record`` writes each state once, and two runs record the same data."""

from conftest import REPORT_CONFIG
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from ssl_omni_sim.ros import plant_node
from ssl_omni_sim.ros.run import run_nodes
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.scenarios import Scenario

pytestmark = pytest.mark.ros

#: Topics whose messages carry the stamp of the plant state they belong to.
STAMPED = ('/clock', '/wheel_states', '/odom', '/ground_truth', '/reference_twist',
           '/cmd_vel')
SCENARIO = Scenario('short', (0.0, 0.1), ((0.5, 0.2, 0.0), (0.0, 0.0, 2.0)), 0.2)
STEPS = 200


def _stamp(topic, decoded) -> int:
    stamp = decoded.clock if topic == '/clock' else decoded.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _record(path) -> dict:
    flat, params = load_config(REPORT_CONFIG, node_name='omni_controller')
    run_nodes(params, flat, SCENARIO, record=str(path))
    topics = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            # Decoded: the CDR serializer leaves its alignment padding uninitialised, so
            # equal messages may differ in those bytes.
            topics.setdefault(topic, []).append(
                (message.log_time, _stamp(topic, decoded) if topic in STAMPED else None,
                 repr(decoded)))
    return topics


@pytest.fixture(scope='module')
def recordings(tmp_path_factory):
    """Return two recordings of one run in which the plant sends every state twice."""
    folder = tmp_path_factory.mktemp('once')
    patch = pytest.MonkeyPatch()
    publish = plant_node.OmniPlantNode._publish

    def twice(node, sample):
        # What the plant does while it waits for an answer, here for every state.
        publish(node, sample)
        publish(node, sample)
    patch.setattr(plant_node.OmniPlantNode, '_publish', twice)
    try:
        return _record(folder / 'a.mcap'), _record(folder / 'b.mcap')
    finally:
        patch.undo()


def test_each_state_is_recorded_once(recordings):
    """Every stamped topic has each stamp once: the plant's re-sends are not recorded."""
    for topics in recordings:
        for topic in STAMPED:
            stamps = [stamp for _, stamp, _ in topics[topic]]
            assert len(stamps) == len(set(stamps)), topic
        assert len(topics['/wheel_states']) == STEPS + 1
        assert len(topics['/clock']) == STEPS + 1
        assert len(topics['/wheel_current_commands']) == STEPS


def test_two_runs_record_the_same_data_at_the_same_times(recordings):
    """Same messages, same contents, same log times (the state's stamp) on every topic."""
    first, second = recordings
    assert set(first) == set(second)
    for topic in first:
        assert first[topic] == second[topic], topic
