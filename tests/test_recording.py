"""The recorder's core without DDS (regolith_bringup.recording): which topics `ros2 bag record`'s
options choose, the QoS that matches every publisher, which topics are skipped and why, and how each
message is stamped into the bag; the options meeting the parameters (regolith_bringup.nodes.parameters)."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from regolith_bringup.bag import BagError, BagReader, BagWriter
from regolith_bringup.bag import qos as bag_qos
from regolith_bringup.nodes.parameters import RecorderConfig, add_record_arguments, with_parameters
from regolith_bringup.recording import (
    DRAIN_MAX_S,
    DRAIN_QUIET_S,
    RECORD_BATCH_S,
    Recording,
    TopicSelection,
    check_options,
    drain,
    is_hidden,
    message_class,
    open_bag,
    record_until,
    request_qos,
)


def test_selection_follows_ros2_bag_record():
    everything = TopicSelection()  # no topic, no regex: every topic
    assert everything.wanted('/joint_states') and not everything.wanted('/_hidden/x')
    assert is_hidden('/a/_b') and not is_hidden('/a_b')
    explicit = TopicSelection(['/joint_states', '/_hidden/x'])
    assert explicit.wanted('/_hidden/x') and not explicit.wanted('/clock')  # explicit: even a hidden one
    by_regex = TopicSelection(regex='^/camera_', exclude_regex='info$')
    assert by_regex.wanted('/camera_front/depth/image_raw') and not by_regex.wanted('/camera_front/depth/camera_info')
    assert not by_regex.wanted('/joint_states')
    excluded = TopicSelection(['/a', '/b'], exclude_topics=['/b'])
    assert excluded.wanted('/a') and not excluded.wanted('/b')  # an exclusion wins over a topic given
    hidden = TopicSelection(all_topics=True, include_hidden=True, exclude_regex='^/rosout')
    assert hidden.wanted('/_hidden/x') and not hidden.wanted('/rosout')
    assert TopicSelection(['/a'], all_topics=True).wanted('/b')  # -a and topics: ros2 bag refuses before


def _offer(reliability='reliable', durability='volatile'):
    return bag_qos.make_profile(reliability=reliability, durability=durability)


def test_the_request_matches_every_publisher():
    latched = request_qos('/t', [_offer(durability='transient_local')] * 2)
    assert latched.reliable and latched.transient_local and not latched.warnings
    mixed = request_qos('/t', [_offer(), _offer('best_effort', 'transient_local')])
    assert not mixed.reliable and not mixed.transient_local
    assert len(mixed.warnings) == 2 and 'BEST_EFFORT' in mixed.warnings[0] and 'VOLATILE' in mixed.warnings[1]
    assert request_qos('/t', [_offer('best_effort')]) == request_qos('/t', [_offer('best_effort')] * 3)


class FakeWriter:
    def __init__(self, refuse=()):
        self.refuse, self.topics, self.messages = set(refuse), {}, []

    def add_topic(self, name, type_name, *, offered_qos_profiles, type_description_hash):
        if name in self.refuse:
            raise BagError(f"no definition of {type_name}")
        self.topics[name] = (type_name, offered_qos_profiles, type_description_hash)

    def write(self, topic, data, log_time, publish_time, sequence=0):
        self.messages.append((topic, data, log_time, publish_time, sequence))


def test_topics_recorded_skipped_once_and_looked_at_again():
    warnings = []
    writer = FakeWriter(refuse={'/broken'})
    rec = Recording(writer, TopicSelection(exclude_topics=['/rosout']), warn=warnings.append)
    graph = [('/a', ['std_msgs/msg/String']), ('/two', ['std_msgs/msg/String', 'std_msgs/msg/Int32']),
             ('/broken', ['x/msg/Y']), ('/rosout', ['rcl_interfaces/msg/Log'])]
    assert rec.candidates(graph) == [('/a', 'std_msgs/msg/String'), ('/broken', 'x/msg/Y')]
    assert "has more than one type" in rec.skipped['/two'] and len(warnings) == 1
    assert rec.add('/a', 'std_msgs/msg/String', [_offer()], ['INVALID', 'RIHS01_bb', 'RIHS01_aa'])
    assert writer.topics['/a'][2] == 'RIHS01_aa'  # the first real hash of the publishers'
    assert not rec.add('/broken', 'x/msg/Y', [_offer()], ['INVALID'])
    assert rec.skipped['/broken'] == 'no definition of x/msg/Y' and warnings[-1].endswith('; not recording it')
    # recorded or skipped: never looked at again; a topic without publishers yet is (the node's call)
    assert rec.candidates(graph + [('/later', ['std_msgs/msg/Bool'])]) == [('/later', 'std_msgs/msg/Bool')]
    assert len(warnings) == 2 and rec.counts == {'/a': 0}


def test_each_message_is_stamped_as_rosbag2_does():
    now = [10.0]
    writer = FakeWriter()
    rec = Recording(writer, TopicSelection(), monotonic=lambda: now[0], wall_ns=lambda: 777)
    rec.add('/a', 'std_msgs/msg/String', [_offer()], [])
    assert writer.topics['/a'][2] is None
    now[0] = 12.5
    assert rec.quiet_for() == 2.5
    assert rec.record('/a', b'1', received_ns=100, source_ns=90, sequence=3)
    assert rec.record('/a', b'2', source_ns=95)  # no reception time: the wall clock's
    assert rec.record('/a', b'3', received_ns=200)  # no source time: the log time's
    assert writer.messages == [('/a', b'1', 100, 90, 3), ('/a', b'2', 777, 95, 0), ('/a', b'3', 200, 200, 0)]
    assert rec.counts == {'/a': 3} and rec.message_count == 3 and rec.quiet_for() == 0.0

    sim = Recording(FakeWriter(), TopicSelection(), use_sim_time=True)
    sim.add('/a', 'std_msgs/msg/String', [_offer()], [])
    assert not sim.record('/a', b'x', received_ns=100, sim_now_ns=0)  # before the first /clock: nothing
    assert sim.record('/a', b'y', received_ns=100, source_ns=5, sim_now_ns=4_000)
    assert sim.writer.messages == [('/a', b'y', 4_000, 5, 0)] and sim.counts == {'/a': 1}


def test_a_taken_message_is_recorded_from_its_info_and_summed_up():
    writer = FakeWriter()
    rec = Recording(writer, TopicSelection(), wall_ns=lambda: 777)
    rec.add('/b', 'std_msgs/msg/String', [_offer()], [])
    rec.add('/a', 'std_msgs/msg/String', [_offer()], [])
    assert rec.record_taken('/a', b'1', {'received_timestamp': 100, 'source_timestamp': 90,
                                        'publication_sequence_number': 4})
    assert rec.record_taken('/a', b'2', {})  # rmw without timestamps: the wall clock's
    assert writer.messages == [('/a', b'1', 100, 90, 4), ('/a', b'2', 777, 777, 0)]
    assert rec.summary({'message_count': 2}, '/bags/x') == \
        ['Recorded 2 message(s) on 2 topic(s) to /bags/x:', '  /a: 2', '  /b: 0']
    assert message_class('std_msgs/msg/String').__name__ == 'String'
    with pytest.raises(ValueError):
        message_class('std_msgs/String')


class _Spinner:
    """An executor's spin_once over a fake clock: each call takes `cost` s and records what
    `arrivals` says comes in at that time."""

    def __init__(self, rec, arrivals, now):
        self.rec, self.arrivals, self.now, self.timeouts = rec, arrivals, now, []

    def __call__(self, timeout):
        self.timeouts.append(timeout)
        for _ in range(self.arrivals(self.now[0])):
            self.rec.record('/a', b'x', received_ns=1)
        self.now[0] += 0.001


class _Stop:
    def __init__(self, now, at):
        self.now, self.at, self.waits = now, at, []

    def is_set(self):
        return self.now[0] >= self.at

    def wait(self, seconds):
        self.waits.append(seconds)
        self.now[0] += seconds


def test_the_loop_batches_its_waits_and_drains_what_is_queued_at_the_end():
    now = [0.0]
    rec = Recording(FakeWriter(), TopicSelection(), monotonic=lambda: now[0])
    rec.add('/a', 'std_msgs/msg/String', [_offer()], [])
    spin = _Spinner(rec, lambda t: 3 if t < 0.05 else 0, now)
    stop = _Stop(now, 0.1)
    record_until(rec, spin, stop, lambda: True)
    # a pause after every wait that recorded something, none after an empty one
    assert stop.waits and set(stop.waits) == {RECORD_BATCH_S} and len(stop.waits) == rec.message_count // 3
    assert len(spin.timeouts) > len(stop.waits)
    # draining: until nothing came for DRAIN_QUIET_S, then once without waiting
    before = rec.message_count
    spin.arrivals = lambda t: 1 if t < 0.15 else 0
    drain(rec, spin, lambda: True)
    assert rec.message_count > before and spin.timeouts[-1] == 0 and rec.quiet_for() >= DRAIN_QUIET_S
    # a stream that never goes quiet ends after DRAIN_MAX_S
    spin.arrivals, start = (lambda t: 1), now[0]
    rec.record('/a', b'x', received_ns=1)  # (quiet for long enough already: the drain would end at once)
    drain(rec, spin, lambda: True)
    assert DRAIN_MAX_S <= now[0] - start < DRAIN_MAX_S + 0.01
    calls = len(spin.timeouts)
    drain(rec, spin, lambda: False)  # shut down: nothing more to take
    record_until(rec, spin, _Stop(now, 1e9), lambda: False)
    assert len(spin.timeouts) == calls


def test_recording_into_a_real_bag(tmp_path):
    writer = BagWriter(str(tmp_path / 'bag'))
    rec = Recording(writer, TopicSelection(['/chatter']))
    assert rec.candidates([('/chatter', ['std_msgs/msg/String']), ('/other', ['std_msgs/msg/String'])]) == \
        [('/chatter', 'std_msgs/msg/String')]
    assert rec.add('/chatter', 'std_msgs/msg/String', [_offer(durability='transient_local')], [])
    cdr = b'\x00\x01\x00\x00\x03\x00\x00\x00hi\x00\x00'  # std_msgs/String "hi"
    rec.record('/chatter', cdr, received_ns=2_000, source_ns=1_000, sequence=7)
    writer.close()
    reader = BagReader(str(tmp_path / 'bag'))
    (msg,) = list(reader.messages(['/chatter']))
    assert (msg.data, msg.log_time, msg.publish_time) == (cdr, 2_000, 1_000)
    assert reader.topics['/chatter'].offered_qos_profiles[0]['durability'] == 'transient_local'


def _options(*argv):
    parser = argparse.ArgumentParser()
    add_record_arguments(parser)
    return parser.parse_args(list(argv)), parser.parse_args([])


def test_an_option_given_wins_over_its_parameter(tmp_path):
    args, defaults = _options('-o', str(tmp_path / 'cli'), '--polling-interval', '50')
    config = RecorderConfig(output=str(tmp_path / 'param'), polling_interval=20, all_topics=True,
                            topics=('', '/a'), custom_data=('run=1',), flush_interval=0.5)
    merged = with_parameters(args, defaults, config)
    assert merged.output == str(tmp_path / 'cli') and merged.polling_interval == 50  # the command line's
    assert merged.all_topics and merged.flush_interval == 0.5 and merged.custom_data == ['run=1']
    assert merged.topics == ['/a']  # '' items are unset (a YAML list cannot be empty in every parser)
    assert args.polling_interval == 50 and not args.all_topics  # args itself unchanged
    assert with_parameters(*_options(), RecorderConfig()).output is None  # '' = a timestamped name
    assert check_options(merged) == 'Invalid choice: Can not specify topics and -a at the same time.'
    (tmp_path / 'cli').mkdir()
    assert 'already exists' in check_options(_options('-o', str(tmp_path / 'cli'))[0])
    assert check_options(_options('-a')[0]) is None


def test_the_options_make_the_selection_and_the_bag(tmp_path):
    args, _ = _options('chatter', '/b', '--exclude-regex', '^/x', '--exclude-topics', 'chatter',
                       '--include-hidden-topics', '-o', str(tmp_path / 'bag'))
    selection = TopicSelection.from_options(args, lambda name: name if name.startswith('/') else '/ns/' + name)
    assert selection.explicit == ['/ns/chatter', '/b'] and selection.exclude_topics == {'/ns/chatter'}
    assert selection.include_hidden and not selection.all_topics and selection.wanted('/b')
    assert not selection.wanted('/ns/chatter') and not selection.wanted('/x/y')
    writer, error = open_bag(args)
    assert error is None and writer.directory == str(tmp_path / 'bag')
    writer.close()
    writer, error = open_bag(args)  # the folder is there now: refused by the options' check
    assert writer is None and 'already exists' in error
    (tmp_path / 'file').write_text('')
    writer, error = open_bag(_options('-o', str(tmp_path / 'file' / 'bag'))[0])  # the bag's refusal
    assert writer is None and error.startswith('[ERROR] [ros2bag]: cannot create output folder')


@pytest.mark.parametrize('module', ['regolith_bringup.recording', 'regolith_bringup.nodes.parameters'])
def test_the_core_and_the_rules_import_without_ros(module):
    script = ("import sys\n"
              "for banned in ('rclpy', 'rosidl_runtime_py', 'std_msgs', 'sensor_msgs'):\n"
              "    sys.modules[banned] = None\n"
              f"import {module}\n")
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
