use super::*;
use crate::replay::Source;
use crate::telemetry::Measured;

/// A transition at `time_s` flying `speed` m/s level (speed bin `speed as usize`, tilt 0).
fn at(time_s: f64, segment: u32, speed: f64) -> Transition {
    let mut state = [0.0; 12];
    state[3] = speed;
    Transition {
        time_s,
        state,
        action: [0.0, 0.0, 0.0, 0.5],
        dt_s: 0.05,
        source: Source::Chirp,
        segment,
        measured: Measured::ALL,
        saturated: false,
    }
}

fn chunk(cell: usize, held_out: bool) -> Chunk {
    Chunk {
        cell,
        held_out,
        transitions: CHUNK,
    }
}

#[test]
fn every_fifth_twenty_seconds_is_held_out() {
    let flight: Vec<_> = (0..20_000)
        .map(|i| at(f64::from(i) / 20.0, 0, 0.0))
        .collect();
    let held = flight.iter().filter(|t| held_out(t)).count();
    assert_eq!(held, 4000);
    assert!(held_out(&at(80.0, 0, 0.0)) && !held_out(&at(79.99, 0, 0.0)));
    assert!(!held_out(&at(100.0, 0, 0.0)));
}

#[test]
fn chunks_end_at_their_length_a_segment_a_gap_and_the_held_out_line() {
    let mut chunker = Chunker::default();
    let mut flight: Vec<Transition> = (0..250).map(|i| at(f64::from(i) * 0.05, 0, 0.5)).collect();
    // A gap of a second, then a new segment, then a gap into the held-out block at 80 s.
    flight.extend((0..10).map(|i| at(13.5 + f64::from(i) * 0.05, 0, 0.5)));
    flight.extend((0..10).map(|i| at(14.0 + f64::from(i) * 0.05, 1, 2.5)));
    flight.extend((0..10).map(|i| at(79.825 + f64::from(i) * 0.05, 1, 2.5)));
    let indices: Vec<usize> = flight.iter().map(|t| chunker.add(t)).collect();
    let chunks = chunker.finish();
    let sizes: Vec<usize> = chunks.iter().map(|c| c.transitions).collect();
    assert_eq!(sizes, [100, 100, 50, 10, 10, 4, 6]);
    assert_eq!(indices[0], 0);
    assert_eq!(indices[249], 2);
    assert_eq!(indices[250], 3, "after the gap");
    assert_eq!(chunks[4].cell, 2 * 6, "2.5 m/s level");
    assert!(!chunks[5].held_out && chunks[6].held_out);
}

#[test]
fn everything_is_kept_within_the_budget() {
    let chunks = vec![chunk(0, false); 10];
    assert!(keep(&chunks, 10 * CHUNK).iter().all(|&k| k));
}

#[test]
fn over_flown_cells_lose_their_oldest_and_the_rare_ones_keep_all() {
    // Forty chunks of hover, three of fast flight among them, two held out.
    let mut chunks = vec![chunk(0, false); 40];
    chunks[5] = chunk(30, false);
    chunks[6] = chunk(30, false);
    chunks[20] = chunk(31, false);
    chunks[10] = chunk(0, true);
    chunks[30] = chunk(0, true);
    let kept = keep(&chunks, 20 * CHUNK);
    assert_eq!(kept.iter().filter(|&&k| k).count(), 20);
    for i in [5, 6, 20, 10, 30] {
        assert!(kept[i], "chunk {i} is rare or held out, and kept");
    }
    // Hover keeps its newest fifteen.
    let hover: Vec<usize> = (0..40)
        .filter(|&i| chunks[i] == chunk(0, false) && kept[i])
        .collect();
    assert_eq!(hover.len(), 15);
    assert_eq!(hover[0], 24, "the oldest hover went first");
}

#[test]
fn the_held_out_share_gives_way_only_beyond_half_the_budget() {
    let mut chunks = vec![chunk(0, true); 30];
    chunks.extend(vec![chunk(3, false); 10]);
    let kept = keep(&chunks, 20 * CHUNK);
    let held: Vec<usize> = (0..30).filter(|&i| kept[i]).collect();
    assert_eq!(
        held,
        (20..30).collect::<Vec<_>>(),
        "the newest ten held out"
    );
    assert!(kept[30..].iter().all(|&k| k), "the rest fits beside them");
}
