use super::*;

fn dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-replay-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn transition(i: u32) -> Transition {
    Transition {
        time_s: f64::from(i) * 0.05,
        state: [f64::from(i); 12],
        action: [0.1, -0.2, 0.3, 0.5],
        dt_s: 0.05,
        source: Source::Chirp,
        segment: i / 10,
    }
}

#[test]
fn round_trips_transitions_and_interrupts() {
    let path = dir("roundtrip").join("replay.bin");
    {
        let (mut writer, loaded) = ReplayWriter::open(&path).unwrap();
        assert!(loaded.transitions.is_empty());
        for i in 0..25 {
            writer.append(&transition(i)).unwrap();
        }
        writer
            .append_interrupt(&Interrupt {
                time_s: 1.2,
                cause: Cause::Tilt { degrees: 52.0 },
            })
            .unwrap();
    }
    let loaded = load(&path).unwrap();
    assert_eq!(
        loaded.transitions,
        (0..25).map(transition).collect::<Vec<_>>()
    );
    assert_eq!(loaded.interrupts[0].cause, Cause::Tilt { degrees: 52.0 });
    assert_eq!(loaded.corrupt_tail_bytes, 0);
}

#[test]
fn a_format_1_file_is_read_and_marked_format_2_before_anything_is_appended() {
    let path = dir("format-1").join("replay.bin");
    let mut bytes = FILE_MAGIC.to_vec();
    bytes.extend_from_slice(&1u32.to_le_bytes());
    bytes.extend_from_slice(&record(KIND_TRANSITION, &encode_transition(&transition(0))));
    std::fs::write(&path, &bytes).unwrap();
    let (mut writer, loaded) = ReplayWriter::open(&path).unwrap();
    assert_eq!(loaded.transitions, vec![transition(0)]);
    writer.append(&transition(1)).unwrap();
    writer.flush().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes[8..12], 2u32.to_le_bytes());
    assert_eq!(load(&path).unwrap().transitions.len(), 2);
}

#[test]
fn an_interrupt_stored_as_text_by_a_first_release_still_loads() {
    let path = dir("text-interrupt").join("replay.bin");
    {
        let (mut writer, _) = ReplayWriter::open(&path).unwrap();
        writer.append(&transition(0)).unwrap();
        let mut payload = 3.5f64.to_le_bytes().to_vec();
        payload.extend_from_slice(b"tilt 38 deg");
        writer
            .write(&record(KIND_INTERRUPT_TEXT, &payload))
            .unwrap();
        writer.append(&transition(1)).unwrap();
    }
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.transitions.len(), 2, "the records after it are read");
    assert_eq!(
        loaded.interrupts,
        vec![Interrupt {
            time_s: 3.5,
            cause: Cause::Described {
                text: "tilt 38 deg".to_owned()
            },
        }]
    );
}

#[test]
fn a_torn_or_corrupted_tail_is_cut_and_never_read_as_data() {
    let path = dir("torn").join("replay.bin");
    {
        let (mut writer, _) = ReplayWriter::open(&path).unwrap();
        for i in 0..10 {
            writer.append(&transition(i)).unwrap();
        }
    }
    let full = std::fs::read(&path).unwrap();
    // A write cut short in the middle of the last record.
    std::fs::write(&path, &full[..full.len() - 40]).unwrap();
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.transitions.len(), 9);
    assert!(loaded.corrupt_tail_bytes > 0);
    // A flipped byte inside record 5: records from there on are not trusted.
    let mut flipped = full.clone();
    let record_len = (full.len() - 12) / 10;
    flipped[12 + 5 * record_len + 30] ^= 0x40;
    std::fs::write(&path, &flipped).unwrap();
    let (mut writer, loaded) = ReplayWriter::open(&path).unwrap();
    assert_eq!(loaded.transitions.len(), 5);
    writer.append(&transition(99)).unwrap();
    drop(writer);
    let reloaded = load(&path).unwrap();
    assert_eq!(
        reloaded.transitions.len(),
        6,
        "the cut tail is gone and the new record follows the good ones"
    );
    assert_eq!(reloaded.transitions[5], transition(99));
    assert_eq!(reloaded.corrupt_tail_bytes, 0);
}

#[test]
fn a_file_that_is_not_a_replay_is_refused_with_a_hint() {
    let path = dir("foreign").join("notes.txt");
    std::fs::write(&path, b"hello, this is not a replay").unwrap();
    let error = load(&path).unwrap_err();
    assert!(
        error.to_string().contains("not a falcon-companion replay"),
        "{error}"
    );
    assert!(
        ReplayWriter::open(&path).is_err(),
        "and it is not overwritten"
    );
    assert_eq!(
        std::fs::read(&path).unwrap(),
        b"hello, this is not a replay"
    );
}
