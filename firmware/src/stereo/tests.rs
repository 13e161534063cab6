extern crate std;
use std::vec;
use std::vec::Vec;

use super::*;

pub(crate) struct Lcg(pub u64);
impl Lcg {
    pub fn next(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as u32
    }
}

fn run_cfg(l: &[u8], r: &[u8], w: usize, h: usize, cfg: &StereoConfig) -> (Vec<i16>, StereoStats) {
    let lv = Gray8View::packed(l, w, h).unwrap();
    let rv = Gray8View::packed(r, w, h).unwrap();
    let mut out = vec![0i16; w * h];
    let mut scratch = vec![0u8; scratch_len(w, h, cfg.max_disp)];
    let st = compute_disparity(&lv, &rv, cfg, &mut out, &mut scratch).unwrap();
    (out, st)
}

#[test]
fn smoke() {
    let (w, h) = (80, 20);
    let mut g = Lcg(1);
    let l: Vec<u8> = (0..w * h).map(|_| g.next() as u8).collect();
    let mut r = l.clone();
    for y in 0..h {
        for x in 0..w {
            r[y * w + x] = l[y * w + (x + 5).min(w - 1)];
        }
    }
    let (out, st) = run_cfg(&l, &r, w, h, &StereoConfig::with_max_disp(16));
    std::println!("{st:?}");
    std::println!("{:?}", &out[10 * w..11 * w]);
    assert_eq!(out[10 * w + 40], 5 * 16);
}
