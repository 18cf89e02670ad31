use super::*;

/// Adds `episodes` episodes of `len` steps; the frame's first byte encodes (episode, step).
fn fill(r: &mut Replay, episodes: usize, len: usize) {
    let mut mask = vec![0u8; MASK_PIXELS];
    for e in 0..episodes {
        for s in 0..len {
            let mut frame = vec![0u8; FRAME_BYTES];
            frame[0] = e as u8;
            frame[1] = s as u8;
            mask[s] = 1;
            r.add(&Transition {
                frame: &frame,
                mask: &mask,
                action: &[s as f32],
                reward: s as f32,
                is_first: s == 0,
                is_terminal: false,
                is_last: s + 1 == len,
            })
            .unwrap();
        }
    }
}

/// The newest stored steps in order, across the ring's wrap, with is_first at the
/// sequence's start and where an episode starts.
#[test]
fn recent_is_the_newest_steps_in_order() {
    let mut r = Replay::new(ReplayConfig { capacity: 10 }, 1).unwrap();
    fill(&mut r, 3, 4); // 12 steps into 10 slots: the ring has wrapped.
    let b = r.recent(6, Device::Cpu).unwrap();
    assert_eq!(b.frames.size(), [1, 6, 3, 64, 64]);
    // Frame bytes 0, 1 (episode, step) are channels 0 and 1 of pixel (0, 0).
    let ep: Vec<u8> =
        Vec::try_from(b.frames.get(0).select(1, 0).select(1, 0).select(1, 0)).unwrap();
    let st: Vec<u8> =
        Vec::try_from(b.frames.get(0).select(1, 1).select(1, 0).select(1, 0)).unwrap();
    assert_eq!(ep, [1, 1, 2, 2, 2, 2]);
    assert_eq!(st, [2, 3, 0, 1, 2, 3]);
    let first: Vec<f32> = Vec::try_from(b.is_first.get(0)).unwrap();
    assert_eq!(first, [1.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    // Asking for more than is stored gives what there is.
    assert_eq!(r.recent(50, Device::Cpu).unwrap().frames.size()[1], 10);
    let empty = Replay::new(ReplayConfig { capacity: 10 }, 1).unwrap();
    assert!(empty.recent(3, Device::Cpu).is_err());
}

#[test]
fn mask_packing_round_trips() {
    let m: Vec<u8> = (0..MASK_PIXELS).map(|i| ((i * 7) % 3 == 0) as u8).collect();
    let mut p = vec![0u8; MASK_BYTES];
    pack_mask(&m, &mut p);
    let mut back = vec![0u8; MASK_PIXELS];
    unpack_mask(&p, &mut back);
    assert_eq!(m, back);
}

#[test]
fn never_crosses_an_episode_start_without_is_first() {
    let mut r = Replay::new(ReplayConfig { capacity: 500 }, 1).unwrap();
    fill(&mut r, 40, 7); // 280 steps
    let mut rng = Rng::new(0);
    let b = r.sample(32, 20, &mut rng, Device::Cpu).unwrap();
    let frames = Vec::<u8>::try_from(
        b.frames
            .permute([0, 1, 3, 4, 2])
            .contiguous()
            .flatten(0, -1),
    )
    .unwrap();
    let first = Vec::<f32>::try_from(b.is_first.flatten(0, -1)).unwrap();
    let actions = Vec::<f32>::try_from(b.actions.flatten(0, -1)).unwrap();
    for seq in 0..32 {
        for t in 0..20 {
            let k = seq * 20 + t;
            let (ep, step) = (frames[k * FRAME_BYTES], frames[k * FRAME_BYTES + 1]);
            if t == 0 {
                assert_eq!(first[k], 1.0);
                continue;
            }
            let (pep, pstep) = (
                frames[(k - 1) * FRAME_BYTES],
                frames[(k - 1) * FRAME_BYTES + 1],
            );
            let consecutive = ep == pep && step == pstep + 1;
            // Either the next step of the same episode, or a junction marked is_first.
            assert!(
                consecutive || first[k] == 1.0,
                "seq {seq} t {t}: ({pep},{pstep}) → ({ep},{step})"
            );
            if consecutive {
                assert_eq!(first[k], 0.0);
                assert_eq!(actions[k], step as f32);
            } else {
                assert_eq!(actions[k], 0.0);
            }
        }
    }
    assert_eq!(b.masks.size(), vec![32, 20, 64, 64]);
    assert_eq!(b.frames.size(), vec![32, 20, 3, 64, 64]);
}

/// Adds one episode per entry of `lens`: frame bytes 0, 1, 2 are (episode, step, length);
/// with `running`, the last episode has no last step yet.
fn fill_lengths(r: &mut Replay, lens: &[usize], running: bool) {
    let mask = vec![0u8; MASK_PIXELS];
    for (e, &len) in lens.iter().enumerate() {
        for s in 0..len {
            let mut frame = vec![0u8; FRAME_BYTES];
            frame[..3].copy_from_slice(&[e as u8, s as u8, len as u8]);
            let open = running && e + 1 == lens.len();
            r.add(&Transition {
                frame: &frame,
                mask: &mask,
                action: &[s as f32],
                reward: 0.0,
                is_first: s == 0,
                is_terminal: false,
                is_last: s + 1 == len && !open,
            })
            .unwrap();
        }
    }
}

#[test]
fn after_an_episode_ends_a_chunk_continues_at_another_episodes_first_step() {
    // Spec §2.5: episodes of 1 to 30 steps (the last one still running); 2,000 chunks of 24.
    let lens: Vec<usize> = (0..60).map(|e| [1, 2, 5, 30, 11, 3][e % 6]).collect();
    let mut r = Replay::new(ReplayConfig { capacity: 10_000 }, 1).unwrap();
    fill_lengths(&mut r, &lens, true);
    // 8 batches of 250 chunks (a batch holds every frame: 74 MB each).
    let (batch, length) = (250, 24);
    let (mut junctions, mut into_long, mut starts_on_last) = (0, 0, 0);
    let mut rng = Rng::new(3);
    for _ in 0..8 {
        let b = r.sample(batch, length, &mut rng, Device::Cpu).unwrap();
        let byte = |i: i64| {
            Vec::<u8>::try_from(
                b.frames
                    .select(2, i)
                    .select(2, 0)
                    .select(2, 0)
                    .flatten(0, -1),
            )
            .unwrap()
        };
        let (px, st, ln) = (byte(0), byte(1), byte(2));
        let first = Vec::<f32>::try_from(b.is_first.flatten(0, -1)).unwrap();
        for seq in 0..batch {
            let k0 = seq * length;
            // A chunk starts at any step of its episode but the last.
            if st[k0] + 1 == ln[k0] && usize::from(px[k0]) + 1 != lens.len() {
                starts_on_last += 1;
            }
            for t in 1..length {
                let k = k0 + t;
                let consecutive = px[k] == px[k - 1] && st[k] == st[k - 1] + 1;
                if consecutive {
                    assert_eq!(first[k], 0.0);
                    continue;
                }
                // Every step after an episode's last (or the running episode's newest) is an
                // episode's first step, marked is_first.
                let ended = st[k - 1] + 1 == ln[k - 1];
                assert!(ended, "seq {seq} t {t}: a junction inside an episode");
                assert_eq!(first[k], 1.0, "seq {seq} t {t}");
                assert_eq!(
                    st[k], 0,
                    "seq {seq} t {t}: continued at step {} of episode {}",
                    st[k], px[k]
                );
                junctions += 1;
                into_long += usize::from(ln[k] == 30);
            }
        }
    }
    let batch = 8 * batch;
    // Only the one-step episodes have nothing but a last step: they start a chunk only
    // after every redraw landed on a last step, which almost never happens.
    assert!(
        starts_on_last * 1000 < batch,
        "{starts_on_last} chunks began at a last step"
    );
    // The next episode is drawn in proportion to its length: 30 of every 52 stored steps.
    let share = into_long as f64 / junctions as f64;
    assert!(
        junctions > 1500 && (share - 30.0 / 52.0).abs() < 0.04,
        "{junctions} junctions, {share:.3} into 30-step episodes"
    );
}

#[test]
fn ring_overwrites_the_oldest_and_reports_size() {
    let mut r = Replay::new(ReplayConfig { capacity: 100 }, 1).unwrap();
    fill(&mut r, 30, 5);
    assert_eq!(r.len(), 100);
    assert_eq!(r.added(), 150);
    assert!(r.bytes() >= 100 * FRAME_BYTES);
    // Only episodes 10..29 remain (the last 100 steps).
    let b = r.sample(64, 3, &mut Rng::new(1), Device::Cpu).unwrap();
    let eps = Vec::<u8>::try_from(
        b.frames
            .select(2, 0)
            .select(2, 0)
            .select(2, 0)
            .flatten(0, -1),
    )
    .unwrap();
    assert!(eps.iter().all(|&e| (10..30).contains(&e)), "{eps:?}");
}

#[test]
fn checkpoint_round_trip_and_errors() {
    let mut r = Replay::new(ReplayConfig { capacity: 64 }, 1).unwrap();
    fill(&mut r, 12, 7);
    assert_eq!((r.first_stored(), r.added()), (84 - 64, 84));
    // Two segments, the first partly older than what is needed, as a resume reads them.
    let seg =
        |from, to| Loaded::from_tensors(std::path::Path::new("seg"), r.rows(from, to).unwrap());
    let mut s = Replay::new(ReplayConfig { capacity: 64 }, 1).unwrap();
    assert_eq!(s.push_rows(&seg(20, 50), "", 0).unwrap(), 30);
    assert_eq!(s.push_rows(&seg(40, 84), "", 10).unwrap(), 34);
    s.set_added(84).unwrap();
    assert_eq!((s.len(), s.added()), (r.len(), r.added()));
    let (a, b) = (
        r.sample(4, 9, &mut Rng::new(3), Device::Cpu).unwrap(),
        s.sample(4, 9, &mut Rng::new(3), Device::Cpu).unwrap(),
    );
    assert!(a.frames.equal(&b.frames) && a.is_first.equal(&b.is_first) && a.masks.equal(&b.masks));
    assert!(r.rows(10, 30).is_err(), "rows already overwritten");
    assert!(r.rows(80, 90).is_err(), "rows not added yet");
    // A segment of another action size is refused with the tensor's name.
    let mut wide = Replay::new(ReplayConfig { capacity: 64 }, 2).unwrap();
    let e = wide.push_rows(&seg(20, 30), "", 0).unwrap_err().to_string();
    assert!(e.contains("`actions`") && e.contains("[10, 2]"), "{e}");
    assert!(Replay::new(ReplayConfig { capacity: 8 }, 1)
        .unwrap()
        .sample(1, 1, &mut Rng::new(0), Device::Cpu)
        .is_err());
    let bad = Transition {
        frame: &[0; 5],
        mask: &[0; MASK_PIXELS],
        action: &[0.0],
        reward: 0.0,
        is_first: true,
        is_terminal: false,
        is_last: false,
    };
    assert!(r.add(&bad).is_err());
}
