use super::*;

/// CRC-32C's check value (RFC 3720: "123456789" → 0xE3069283), masked as TensorFlow's
/// `crc32c::Mask` does (rotate right by 15, add 0xa282ead8).
#[test]
fn masked_crc_of_the_check_string() {
    assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
}

#[test]
fn png_round_trips_rgb_and_grey() {
    for channels in [1u32, 3] {
        let image = Image {
            width: 5,
            height: 3,
            channels,
            data: (0..15 * channels).map(|i| (i * 17 % 256) as u8).collect(),
        };
        assert_eq!(unpng(&png(&image).unwrap()).unwrap(), image);
    }
    assert!(unpng(b"not a png").is_err());
}

#[test]
fn events_are_framed_records() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    w.scalars(5, 1.0, &[("a/b".into(), 2.5), ("a/nan".into(), f64::NAN)])
        .unwrap();
    w.flush().unwrap();
    let bytes = std::fs::read(w.path()).unwrap();
    let mut at = 0;
    let mut events = Vec::new();
    while at < bytes.len() {
        let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
        let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
        assert_eq!(crc, masked_crc(&bytes[at..at + 8]));
        let data = &bytes[at + 12..at + 12 + len];
        let dcrc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
        assert_eq!(dcrc, masked_crc(data));
        events.push(Event::decode(data).unwrap());
        at += 16 + len;
    }
    assert_eq!(events.len(), 2);
    assert_eq!(
        events[0].what,
        Some(What::FileVersion("brain.Event:2".into()))
    );
    let Some(What::Summary(s)) = &events[1].what else {
        panic!("{:?}", events[1]);
    };
    assert_eq!(events[1].step, 5);
    // The non-finite value is left out (TensorBoard would plot it as a gap anyway).
    assert_eq!(s.value.len(), 1);
    assert_eq!(s.value[0].tag, "a/b");
    assert_eq!(s.value[0].payload, Some(Payload::SimpleValue(2.5)));
}
