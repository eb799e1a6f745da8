"""Every bag the suite writes passes the official MCAP reader strictly (issue 13 item 3): a shared test helper.

``audit_mcap(path)`` reads one ``.mcap`` file with ``mcap``'s reader and ``validate_crcs=True`` (chunk CRCs, and the
data-section and summary CRCs through the stream reader), then decodes every message with ``mcap_ros2``'s decoder
from the file's own ros2msg schemas; it raises AssertionError naming the file and the first problem, and returns
the number of messages decoded. ``conftest`` runs it after every test on the bags that appeared under the session's
temporary directory.
"""
from __future__ import annotations

from pathlib import Path


def audit_mcap(path) -> int:
    from mcap.reader import make_reader
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    try:
        with open(path, 'rb') as f:
            records = list(StreamReader(f, validate_crcs=True).records)
        data_end = next(r for r in records if isinstance(r, DataEnd))
        footer = next(r for r in records if isinstance(r, Footer))
        assert data_end.data_section_crc != 0, 'data section CRC is 0'
        assert footer.summary_crc != 0, 'summary CRC is 0'
        n = 0
        with open(path, 'rb') as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for ch in reader.get_summary().channels.values():
                assert ch.metadata.get('topic_type_hash', '').startswith('RIHS01_'), \
                    f'channel {ch.topic} has no topic_type_hash'
            for _schema, _channel, _message, _decoded in reader.iter_decoded_messages():
                n += 1
    except AssertionError as exc:
        raise AssertionError(f'{path}: {exc}') from None
    except Exception as exc:  # noqa: BLE001 - any reader / decoder error is a failed audit of this file
        raise AssertionError(f'{path}: the official reader failed: {type(exc).__name__}: {exc}') from None
    return n
