from drivers.drive.emcy import decode, explain


def test_known_codes():
    assert explain(0x8611) == "following error"
    assert explain(0x2310) == "continuous over-current"
    assert explain(0x3210) == "DC link over-voltage"
    assert "encoder" in explain(0x7305)


def test_fallback_to_class():
    assert explain(0x2399).startswith("current on device output side")
    assert explain(0x4ABC) == "temperature"
    assert explain(0xFF42).startswith("device specific")


def test_decode_frame():
    f = decode(bytes([0x11, 0x86, 0x80, 1, 2, 3, 4, 5]))
    assert (f.code, f.register, f.data) == (0x8611, 0x80, b"\x01\x02\x03\x04\x05")
    assert not f.is_reset and f.explanation == "following error"
    assert decode(b"\0\0\0").is_reset
