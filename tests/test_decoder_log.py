import os

from recsm_export.stream.decoder_log import DecoderLog


def test_ffmpeg_lines_are_counted_and_everything_still_reaches_stderr(capfd):
    with DecoderLog() as log:
        # as on a terminal: a progress bar redrawn with \r and an escape code, FFmpeg's line right after it
        os.write(2, b"\r\x1b[2Krecsm-run 10 frames\x1b[0m[ffv1 @ 0x55d9] slice CRC mismatch 5FEF9906!at 300\n")
        os.write(2, b"[matroska,webm @ 0x55f7] 0x00 at pos 185788 invalid\nan ordinary line\n")
        log.sync()
        assert log.count == 2
        assert log.errors == ["[ffv1 @ 0x55d9] slice CRC mismatch 5FEF9906!at 300", "[matroska,webm @ 0x55f7] 0x00 at pos 185788 invalid"]
    os.write(2, b"after\n")
    err = capfd.readouterr().err
    assert "slice CRC mismatch" in err and "an ordinary line" in err and err.endswith("after\n")
    assert "recsm-decoder-log-sync" not in err
