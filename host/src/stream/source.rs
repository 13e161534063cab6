//! Where the frames of PNG folders and raw RGB files come from, each frame checked before it
//! is sent (videos and capture devices come through `crate::video`).

use super::*;

/// Where frames come from.
#[derive(Debug)]
pub enum Source {
    /// Left/right PNG pairs, sent as `Separate`.
    Pairs(Vec<(PathBuf, PathBuf)>),
    /// Side-by-side PNGs.
    SideBySide(Vec<PathBuf>),
    /// A raw RGB8 file.
    Raw {
        /// The file.
        file: File,
        /// Its path.
        path: PathBuf,
        /// Size of one view.
        view: (u16, u16),
        /// Layout.
        layout: RawLayout,
        /// Frames in the file.
        frames: u64,
    },
}

/// One frame ready to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceFrame {
    /// Width as carried in FRAME_HEADER (whole image for side-by-side, one view otherwise).
    pub width: u16,
    /// Height.
    pub height: u16,
    /// Layout.
    pub layout: Layout,
    /// The payload.
    pub pixels: Vec<u8>,
}

pub(crate) fn pngs_in(dir: &Path) -> Result<Vec<PathBuf>, Failure> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| Failure::BadInput(format!("{}: {e}", dir.display())))?;
    let mut out: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    out.sort();
    Ok(out)
}

pub(crate) fn dimension(v: usize, what: &str, path: &Path) -> Result<u16, Failure> {
    u16::try_from(v)
        .ok()
        .filter(|d| (1..=MAX_DIMENSION).contains(d))
        .ok_or_else(|| {
            Failure::BadInput(format!(
                "{}: {what} {v} is outside 1..={MAX_DIMENSION}",
                path.display()
            ))
        })
}

impl Source {
    /// Finds the frames at `path` (see [`StreamArgs`]).
    pub fn open(path: &Path, size: Option<(u16, u16)>, layout: RawLayout) -> Result<Self, Failure> {
        let meta = std::fs::metadata(path)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
        if meta.is_file() {
            let view = size.ok_or_else(|| {
                Failure::BadInput(format!(
                    "{} is a raw video file: give the size of one view with --size WxH",
                    path.display()
                ))
            })?;
            let views = 2u64;
            let frame_len = views * u64::from(view.0) * u64::from(view.1) * 3;
            if meta.len() == 0 || meta.len() % frame_len != 0 {
                return Err(Failure::BadInput(format!(
                    "{}: {} bytes is not a whole number of {}x{} stereo RGB frames ({frame_len} bytes each)",
                    path.display(),
                    meta.len(),
                    view.0,
                    view.1
                )));
            }
            if layout == RawLayout::Sbs && u32::from(view.0) * 2 > u32::from(MAX_DIMENSION) {
                return Err(Failure::BadInput(format!(
                    "side-by-side width {} exceeds {MAX_DIMENSION}",
                    u32::from(view.0) * 2
                )));
            }
            let file = File::open(path)
                .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
            return Ok(Self::Raw {
                file,
                path: path.to_path_buf(),
                view,
                layout,
                frames: meta.len() / frame_len,
            });
        }
        let (left, right) = (path.join("left"), path.join("right"));
        if left.is_dir() && right.is_dir() {
            let l = pngs_in(&left)?;
            let r = pngs_in(&right)?;
            if l.len() != r.len() {
                return Err(Failure::BadInput(format!(
                    "{}: {} left and {} right images",
                    path.display(),
                    l.len(),
                    r.len()
                )));
            }
            for (a, b) in l.iter().zip(&r) {
                if a.file_name() != b.file_name() {
                    return Err(Failure::BadInput(format!(
                        "{} has no partner named {:?} in right/",
                        a.display(),
                        a.file_name().unwrap_or_default()
                    )));
                }
            }
            if l.is_empty() {
                return Err(Failure::BadInput(format!(
                    "{}: left/ holds no PNG",
                    path.display()
                )));
            }
            return Ok(Self::Pairs(l.into_iter().zip(r).collect()));
        }
        let all = pngs_in(path)?;
        let lefts: Vec<&PathBuf> = all
            .iter()
            .filter(|p| {
                p.file_stem()
                    .and_then(|s| s.to_str())
                    .is_some_and(|s| s.ends_with("_left"))
            })
            .collect();
        if !lefts.is_empty() {
            let mut pairs = Vec::new();
            for l in lefts {
                let stem = l.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
                let base = &stem[..stem.len() - "_left".len()];
                let r = l.with_file_name(format!("{base}_right.png"));
                if !r.is_file() {
                    return Err(Failure::BadInput(format!(
                        "{} has no partner {}",
                        l.display(),
                        r.display()
                    )));
                }
                pairs.push((l.clone(), r));
            }
            return Ok(Self::Pairs(pairs));
        }
        if all.is_empty() {
            return Err(Failure::BadInput(format!(
                "{}: no PNG frames (expected NAME_left.png/NAME_right.png pairs, left/ and right/ \
                 subfolders, or side-by-side PNGs)",
                path.display()
            )));
        }
        Ok(Self::SideBySide(all))
    }

    /// Frames in the source.
    pub fn len(&self) -> u64 {
        match self {
            Self::Pairs(p) => p.len() as u64,
            Self::SideBySide(p) => p.len() as u64,
            Self::Raw { frames, .. } => *frames,
        }
    }

    /// Whether the source has no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Loads frame `i` (`i < len()`).
    pub fn load(&mut self, i: u64) -> Result<SourceFrame, Failure> {
        match self {
            Self::Pairs(pairs) => {
                let (lp, rp) = &pairs[i as usize];
                let l = load_rgb(lp)?;
                let r = load_rgb(rp)?;
                if (l.width, l.height) != (r.width, r.height) {
                    return Err(Failure::BadInput(format!(
                        "{} is {}x{} but {} is {}x{}",
                        lp.display(),
                        l.width,
                        l.height,
                        rp.display(),
                        r.width,
                        r.height
                    )));
                }
                let mut pixels = l.data;
                pixels.extend_from_slice(&r.data);
                Ok(SourceFrame {
                    width: dimension(l.width, "width", lp)?,
                    height: dimension(l.height, "height", lp)?,
                    layout: Layout::Separate,
                    pixels,
                })
            }
            Self::SideBySide(paths) => {
                let p = &paths[i as usize];
                let img = load_rgb(p)?;
                if img.width % 2 != 0 {
                    return Err(Failure::BadInput(format!(
                        "{}: a side-by-side image needs an even width, it is {}",
                        p.display(),
                        img.width
                    )));
                }
                Ok(SourceFrame {
                    width: dimension(img.width, "width", p)?,
                    height: dimension(img.height, "height", p)?,
                    layout: Layout::SideBySide,
                    pixels: img.data,
                })
            }
            Self::Raw {
                file,
                path,
                view,
                layout,
                ..
            } => {
                let len = 2 * usize::from(view.0) * usize::from(view.1) * 3;
                let mut pixels = vec![0u8; len];
                file.seek(SeekFrom::Start(i * len as u64))
                    .and_then(|_| file.read_exact(&mut pixels))
                    .map_err(|e| Failure::Device(format!("{}: {e}", path.display())))?;
                Ok(match layout {
                    RawLayout::Sbs => SourceFrame {
                        width: view.0 * 2,
                        height: view.1,
                        layout: Layout::SideBySide,
                        pixels,
                    },
                    RawLayout::Separate => SourceFrame {
                        width: view.0,
                        height: view.1,
                        layout: Layout::Separate,
                        pixels,
                    },
                })
            }
        }
    }
}
