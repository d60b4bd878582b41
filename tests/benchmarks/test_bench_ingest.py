"""Ingest throughput on the sample recording (run with ``./dev bench``).

The figure of merit is wrench messages per second end to end: scanning the file,
decompressing every chunk, and decoding the wrench topic into arrays.
"""

from pathlib import Path

from nmrf.pipeline.ingest import IngestSettings, ingest_scan
from nmrf.pipeline.mcapscan import scan
from nmrf.pipeline.topics import WRENCH, decode, find_channel

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample" / "unconstrained.mcap"


def _wrench():
    sc = scan(SAMPLE)
    st, _, _ = decode(sc, find_channel(sc, "/ft_sensor/wrench", WRENCH, "wrench"))
    return st.size


def test_wrench_topic_end_to_end(benchmark):
    n = benchmark(_wrench)
    benchmark.extra_info["wrench_messages"] = n
    benchmark.extra_info["messages_per_s"] = n / benchmark.stats.stats.median


def test_generic_decoder_reference(benchmark):
    """mcap-ros2-support's generic decoder on the same topic, for comparison."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    def generic():
        n = 0
        with open(SAMPLE, "rb") as fh:
            for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=["/ft_sensor/wrench"], log_time_order=False):
                n += 1
        return n
    n = benchmark.pedantic(generic, rounds=2, iterations=1)
    benchmark.extra_info["messages_per_s"] = n / benchmark.stats.stats.median


def test_whole_ingest_of_one_sample(benchmark):
    res = benchmark.pedantic(lambda: ingest_scan(scan(SAMPLE), IngestSettings()), rounds=3, iterations=1)
    assert len(res.cases) > 30
