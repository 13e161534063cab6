//! The cycle benchmark's frames: every cycle whose frame shows the tip of interest reports a
//! valid tip, the first cycle included. The 12 frames jump a second apart (the follow script
//! sampled over its length) and cycle, so they exercise two things a smooth run hides: a tip
//! that needs the dense map where no band has been computed yet (the frame's band goes to the
//! tip), and a track table filled with tracks left at earlier positions (a new detection takes
//! the slot of the track unseen for longest).

use autoscope_hil::bench::{self, DISTINCT_FRAMES};

#[test]
fn every_cycle_whose_frame_shows_the_tip_reports_one() {
    let cfg = bench::bench_config(1);
    let (mut frames, visible): (Vec<_>, Vec<bool>) = bench::render_frames(&cfg).into_iter().unzip();
    let shown = visible.iter().filter(|&&v| v).count();
    assert!(
        shown > 0 && shown < DISTINCT_FRAMES,
        "the frames must show the tip in some and not all: {visible:?}"
    );
    // Three rounds of the 12 frames: the second and third meet the tracks the first left.
    let cycles = 3 * DISTINCT_FRAMES as u32;
    let b = bench::run(&cfg, &mut frames, &visible, cycles).expect("bench run");
    assert_eq!(b.tip_visible_cycles as usize, 3 * shown);
    assert_eq!(
        b.tip_valid_cycles, b.tip_visible_cycles,
        "cycles with a valid tip against cycles whose frame shows it: {b:?}"
    );
    // One band a frame (the tip's band when it needs the map there, else the stalest): a
    // whole map spans at least as many frames as it has bands, more when the tip's band is
    // computed out of turn.
    let bands = u32::from(autoscope_hil::controller::firmware_config(&cfg).dense_bands);
    assert!(
        b.dense_refresh_frames >= bands && b.dense_refresh_frames < 3 * bands,
        "{bands} bands: {b:?}"
    );
}
