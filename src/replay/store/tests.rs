use super::transition::TRANSITION_V2_BYTES;
use super::*;
use crate::replay::Source;
use crate::telemetry::Measured;

fn dir(name: &str) -> crate::scratch::Scratch {
    crate::scratch::Scratch::new(&format!("falcon-replay-{name}-"))
}

fn transition(i: u32) -> Transition {
    Transition {
        time_s: f64::from(i) * 0.05,
        state: [f64::from(i); 12],
        action: [0.1, -0.2, 0.3, 0.5],
        dt_s: 0.05,
        source: Source::Chirp,
        segment: i / 10,
        // Every mark in turn, so a round trip that lost one would show.
        measured: Measured::from_missing_bits((i * 0x155) as u16),
        saturated: i.is_multiple_of(3),
    }
}

#[test]
fn round_trips_transitions_and_interrupts() {
    let scratch = dir("roundtrip");
    let path = scratch.path().join("replay.bin");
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
fn an_older_file_is_read_as_measured_and_marked_this_format_before_anything_is_appended() {
    for version in [1u32, 2] {
        let scratch = dir("format-old");
        let path = scratch.path().join("replay.bin");
        let mut bytes = FILE_MAGIC.to_vec();
        bytes.extend_from_slice(&version.to_le_bytes());
        // A transition as formats 1 and 2 wrote it: without the flags byte.
        let old = encode_transition(&transition(1));
        bytes.extend_from_slice(&record(KIND_TRANSITION, &old[..TRANSITION_V2_BYTES]));
        std::fs::write(&path, &bytes).unwrap();
        let (mut writer, loaded) = ReplayWriter::open(&path).unwrap();
        let measured = Transition {
            measured: Measured::ALL,
            saturated: false,
            ..transition(1)
        };
        assert_eq!(loaded.transitions, vec![measured]);
        writer.append(&transition(2)).unwrap();
        writer.flush().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes[8..12], FORMAT_VERSION.to_le_bytes());
        assert_eq!(
            load(&path).unwrap().transitions,
            vec![measured, transition(2)]
        );
    }
}

#[test]
fn an_interrupt_stored_as_text_by_a_first_release_still_loads() {
    let scratch = dir("text-interrupt");
    let path = scratch.path().join("replay.bin");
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

/// Ten transitions on disk, and the length of one record.
fn ten(name: &str) -> (crate::scratch::Scratch, PathBuf, Vec<u8>, usize) {
    let scratch = dir(name);
    let path = scratch.path().join("replay.bin");
    {
        let (mut writer, _) = ReplayWriter::open(&path).unwrap();
        for i in 0..10 {
            writer.append(&transition(i)).unwrap();
        }
    }
    let full = std::fs::read(&path).unwrap();
    let record_len = (full.len() - 12) / 10;
    (scratch, path, full, record_len)
}

#[test]
fn a_tail_torn_mid_record_is_cut_and_every_record_before_it_reads_back_bit_identical() {
    let (_scratch, path, full, _) = ten("torn");
    // A write cut short in the middle of the last record.
    std::fs::write(&path, &full[..full.len() - 40]).unwrap();
    let loaded = load(&path).unwrap();
    assert_eq!(
        loaded.transitions,
        (0..9).map(transition).collect::<Vec<_>>()
    );
    assert!(loaded.corrupt_tail_bytes > 0 && loaded.torn_tail);
    assert!(loaded.damaged.is_empty());
    let (mut writer, _) = ReplayWriter::open(&path).unwrap();
    writer.append(&transition(99)).unwrap();
    drop(writer);
    let reloaded = load(&path).unwrap();
    assert_eq!(reloaded.transitions.len(), 10);
    assert_eq!(reloaded.transitions[9], transition(99));
    assert_eq!(reloaded.corrupt_tail_bytes, 0);
    let asides = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains("damaged")
        })
        .count();
    assert_eq!(
        asides, 0,
        "a torn record is not damage: nothing is set aside"
    );
}

#[test]
fn a_flipped_byte_costs_only_its_own_record_and_the_damage_is_kept_and_reported() {
    for (name, record) in [("flip-middle", 5), ("flip-first", 0)] {
        let (_scratch, path, full, record_len) = ten(name);
        let mut flipped = full.clone();
        let at = 12 + record * record_len + 30;
        flipped[at] ^= 0x40;
        std::fs::write(&path, &flipped).unwrap();
        let loaded = load(&path).unwrap();
        let survivors: Vec<Transition> = (0..10)
            .filter(|&i| i != record as u32)
            .map(transition)
            .collect();
        assert_eq!(loaded.transitions, survivors, "{name}");
        assert_eq!(
            loaded.damaged,
            vec![Damage {
                offset: (12 + record * record_len) as u64,
                bytes: record_len as u64,
                records: 1
            }],
            "{name}"
        );
        assert_eq!(loaded.corrupt_tail_bytes, 0);
        // The next collection appends after everything; the damaged record stays on disk.
        let (mut writer, _) = ReplayWriter::open(&path).unwrap();
        writer.append(&transition(99)).unwrap();
        drop(writer);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            bytes[12..full.len()],
            flipped[12..],
            "{name}: nothing was cut"
        );
        let reloaded = load(&path).unwrap();
        assert_eq!(reloaded.transitions.len(), 10, "{name}");
        assert_eq!(reloaded.damaged.len(), 1, "{name}");
    }
}

#[test]
fn damaged_bytes_at_the_end_are_copied_aside_before_they_are_cut() {
    let (_scratch, path, full, record_len) = ten("damaged-tail");
    let mut flipped = full.clone();
    let last = 12 + 9 * record_len;
    flipped[last + 30] ^= 0x40;
    std::fs::write(&path, &flipped).unwrap();
    let (_writer, loaded) = ReplayWriter::open(&path).unwrap();
    assert_eq!(loaded.transitions.len(), 9);
    assert!(
        !loaded.torn_tail,
        "a whole record that fails its checksum is damage"
    );
    let aside: Vec<PathBuf> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains("replay.bin.damaged-"))
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    assert_eq!(std::fs::read(&aside[0]).unwrap(), flipped[last..]);
}

#[test]
fn a_file_that_is_not_a_replay_is_refused_with_a_hint() {
    let scratch = dir("foreign");
    let path = scratch.path().join("notes.txt");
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

/// A replay of `count` transitions of 20 Hz flight, one segment.
fn long_replay(path: &Path, count: u32) {
    let (mut writer, _) = ReplayWriter::open(path).unwrap();
    for i in 0..count {
        writer
            .append(&Transition {
                segment: 0,
                ..transition(i)
            })
            .unwrap();
    }
}

#[test]
fn a_file_longer_than_a_piece_reads_whole_and_damage_across_a_piece_edge_costs_one_record() {
    let scratch = dir("pieces");
    let path = scratch.path().join("replay.bin");
    long_replay(&path, 10_000);
    assert_eq!(load(&path).unwrap().transitions.len(), 10_000);
    let mut bytes = std::fs::read(&path).unwrap();
    // The record that holds the first byte of the second mebibyte.
    let at = (1 << 20) + 12;
    bytes[at] ^= 0xFF;
    std::fs::write(&path, &bytes).unwrap();
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.transitions.len(), 9_999);
    assert_eq!(loaded.damaged.len(), 1);
    assert_eq!(loaded.damaged[0].records, 1);
    assert_eq!(loaded.damaged[0].bytes, TRANSITION_RECORD_BYTES);
    assert_eq!(loaded.corrupt_tail_bytes, 0);
}

#[test]
fn compaction_keeps_the_held_out_share_and_what_was_appended_meanwhile() {
    let scratch = dir("compact");
    let path = scratch.path().join("replay.bin");
    // 500 s of hover: 10 000 transitions, 2000 of them held out.
    long_replay(&path, 10_000);
    let (mut writer, _) = ReplayWriter::open(&path).unwrap();
    let up_to = writer.bytes();
    let budget = 12 + 5_000 * TRANSITION_RECORD_BYTES;
    let compacted = compact(&path, up_to, budget).unwrap();
    assert_eq!(compacted.kept + compacted.dropped, 10_000);
    assert!(
        compacted.kept <= 5_000 && compacted.kept > 4_500,
        "{compacted:?}"
    );
    // Flight goes on while the copy is made.
    let late = Transition {
        time_s: 600.0,
        segment: 1,
        ..transition(7)
    };
    writer.append(&late).unwrap();
    writer.swap_in(&compacted).unwrap();
    writer
        .append(&Transition {
            time_s: 600.05,
            ..late
        })
        .unwrap();
    writer.flush().unwrap();
    assert!(!compacted.path.exists(), "the copy is the replay now");
    assert_eq!(writer.bytes(), std::fs::metadata(&path).unwrap().len());
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.transitions.len(), compacted.kept + 2);
    assert_eq!(loaded.transitions[compacted.kept], late);
    let held = |ts: &[Transition]| {
        ts.iter()
            .filter(|t| crate::replay::compaction::held_out(t))
            .count()
    };
    assert_eq!(
        held(&loaded.transitions),
        2_000,
        "the held-out share is whole"
    );
    // What was dropped is the oldest of the flown share.
    let first_trained = loaded
        .transitions
        .iter()
        .find(|t| !crate::replay::compaction::held_out(t))
        .unwrap();
    assert!(first_trained.time_s > 200.0, "{}", first_trained.time_s);
}
