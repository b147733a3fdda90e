//! Mutation fuzzing on stable Rust (cargo-fuzz needs a nightly toolchain, which this
//! project's machines do not have). Each target feeds bytes to the code a user's file or
//! argument reaches; the contract is: return `Ok` or an error value, never panic, never hang,
//! never allocate without bound (the fuzz binaries and tests install `CappedAllocator`).
//!
//! The search keeps, per target, every input that produced an outcome not seen before (a
//! new error message shape): a cheap stand-in for coverage feedback. Inputs that panic are
//! written to `fuzz/crashes/<target>/` and are replayed by
//! `tests/fuzz_smoke.rs::recorded_crashes_are_errors_now`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use embodied_diffusion::model::network::{Network, Preset};

/// Refuses any single allocation above `LIMIT` bytes by aborting with a message: a loader
/// that trusts a size field from the file shows up as a failed fuzz run, not as a machine
/// swapping. Nothing the targets parse legitimately needs more than a few hundred MiB.
pub struct CappedAllocator;

pub const LIMIT: usize = 1 << 30;

unsafe impl GlobalAlloc for CappedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > LIMIT {
            let msg = b"fuzz: an allocation above 1 GiB was requested (unbounded allocation from input)\n";
            let _ = std::io::Write::write_all(&mut std::io::stderr(), msg);
            std::process::abort();
        }
        System.alloc(layout)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > LIMIT {
            let msg = b"fuzz: a reallocation above 1 GiB was requested (unbounded allocation from input)\n";
            let _ = std::io::Write::write_all(&mut std::io::stderr(), msg);
            std::process::abort();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Target {
    /// A weights file: `Network::from_bytes` (safetensors header, metadata config JSON,
    /// tensor names, shapes, dtypes, finiteness).
    Weights,
    /// A conformance vector file up to the GPU work (`conformance::vectors::parse`: store,
    /// `module` / `config` metadata, the module built from its `weights.*` tensors, the
    /// inputs and expected outputs).
    Vectors,
    /// A camera frame in any encoded format (`cli::frame::decode`).
    Frame,
    /// A depth file, PNG or safetensors (`cli::depth::decode`).
    Depth,
    /// The command line's numbers: pose, goal, intrinsics, loss weights.
    Args,
}

impl Target {
    pub const ALL: [Target; 5] = [
        Target::Weights,
        Target::Vectors,
        Target::Frame,
        Target::Depth,
        Target::Args,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Target::Weights => "weights",
            Target::Vectors => "vectors",
            Target::Frame => "frame",
            Target::Depth => "depth",
            Target::Args => "args",
        }
    }

    pub fn parse(s: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == s)
    }

    /// Runs the target on one input: `Ok(())` or the error message (never a panic).
    pub fn run(self, bytes: &[u8]) -> Result<(), String> {
        match self {
            Target::Weights => Network::from_bytes(bytes, "fuzz input")
                .map(|_| ())
                .map_err(|e| e.to_string()),
            Target::Vectors => embodied_diffusion_conformance::vectors::parse(bytes, "fuzz input")
                .map(|_| ())
                .map_err(|e| e.to_string()),
            Target::Frame => embodied_diffusion_cli::frame::decode("fuzz input", bytes).map(|_| ()),
            Target::Depth => {
                let (ext, rest) = match bytes.split_first() {
                    Some((b, rest)) if b % 2 == 0 => ("png", rest),
                    Some((_, rest)) => ("safetensors", rest),
                    None => ("png", bytes),
                };
                embodied_diffusion_cli::depth::decode("fuzz input", ext, rest).map(|_| ())
            }
            Target::Args => {
                let s = String::from_utf8_lossy(bytes);
                use embodied_diffusion_cli::args::*;
                let results = [
                    parse_state(&s).map(|_| ()),
                    parse_pair(&s).map(|_| ()),
                    parse_intrinsics(&s).map(|_| ()),
                    parse_triple(&s).map(|_| ()),
                ];
                if results.iter().any(|r| r.is_ok()) {
                    return Ok(());
                }
                Err(results
                    .into_iter()
                    .filter_map(|r| r.err())
                    .collect::<Vec<_>>()
                    .join(" | "))
            }
        }
    }

    /// Seed inputs built in code (valid files too large to keep in the corpus).
    pub fn builtin_seeds(self) -> Vec<Vec<u8>> {
        match self {
            Target::Weights => vec![
                Network::random_file(Preset::Tiny, 1).expect("tiny random weights"),
                small_safetensors(),
            ],
            Target::Vectors => vec![small_safetensors()],
            Target::Frame | Target::Depth => {
                let mut out = Vec::new();
                let img = image::RgbImage::from_fn(5, 4, |x, y| {
                    image::Rgb([x as u8 * 40, y as u8 * 60, 7])
                });
                let mut png = Vec::new();
                img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .expect("encodes");
                let depth =
                    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(5, 4, |x, y| {
                        image::Luma([(x * 300 + y * 20) as u16])
                    });
                let mut dpng = Vec::new();
                depth
                    .write_to(
                        &mut std::io::Cursor::new(&mut dpng),
                        image::ImageFormat::Png,
                    )
                    .expect("encodes");
                if self == Target::Depth {
                    out.push([vec![0u8], dpng].concat());
                    let data = f32_bytes(&[1.0, 2.0, 0.5, f32::NAN, 3.0, 0.0]);
                    let t = safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        vec![2, 3],
                        &data,
                    )
                    .expect("view");
                    out.push(
                        [
                            vec![1u8],
                            safetensors::serialize([("depth", t)], None).expect("serialises"),
                        ]
                        .concat(),
                    );
                } else {
                    out.push(png);
                    let mut jpg = Vec::new();
                    img.write_to(
                        &mut std::io::Cursor::new(&mut jpg),
                        image::ImageFormat::Jpeg,
                    )
                    .expect("encodes");
                    out.push(jpg);
                }
                out
            }
            Target::Args => vec![
                b"0.1,-0.2,0.3,0,0.05,1.5".to_vec(),
                b"159.9,159.9,111.5,111.5".to_vec(),
                b"20,8".to_vec(),
                b"0.1,1.0,0.05".to_vec(),
            ],
        }
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A two-tensor safetensors file with a config in its metadata.
fn small_safetensors() -> Vec<u8> {
    let data = f32_bytes(&[1.0, 2.0, 3.0, 4.0]);
    let a = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2, 2], &data)
        .expect("view");
    let b = safetensors::tensor::TensorView::new(
        safetensors::Dtype::F16,
        vec![3],
        &[0, 60, 0, 64, 0, 66],
    )
    .expect("view");
    let meta = std::collections::HashMap::from([
        ("module".to_string(), "dinov2".to_string()),
        ("config".to_string(), r#"{"hidden_size": 8, "num_hidden_layers": 1, "num_attention_heads": 2, "patch_size": 2, "image_size": 4}"#.to_string()),
    ]);
    safetensors::serialize(
        [
            ("weights.embeddings.cls_token", a),
            ("inputs.pixel_values", b),
        ],
        Some(meta),
    )
    .expect("serialises")
}

/// A small deterministic generator (xorshift64*), so that a run replays from its seed.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// Integers that break size arithmetic, as text and as little-endian words.
const INTERESTING: [u64; 10] = [
    0,
    1,
    0x7f,
    0xff,
    0x7fff_ffff,
    0xffff_ffff,
    0x1_0000_0000,
    i64::MAX as u64,
    u64::MAX,
    1 << 40,
];

/// One mutation of `input`: bit flips, byte overwrites, deletes, duplications, interesting
/// integers (as bytes or, inside text such as a JSON header, as digits), truncation, or a
/// splice with another corpus entry.
pub fn mutate(rng: &mut Rng, input: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut v = input.to_vec();
    // Half the positions fall in the first 4 KiB, where headers (safetensors JSON, PNG
    // chunks) live; the rest anywhere.
    let pos = |rng: &mut Rng, n: usize| {
        if rng.below(2) == 0 {
            rng.below(n.min(4096))
        } else {
            rng.below(n)
        }
    };
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let n = v.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = pos(rng, n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = pos(rng, n);
                v[i] = rng.next_u64() as u8;
            }
            2 if n > 0 => {
                let i = pos(rng, n);
                let len = 1 + rng.below((n - i).min(64));
                v.drain(i..i + len);
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                let chunk = v[i..i + len].to_vec();
                let at = rng.below(n + 1);
                v.splice(at..at, chunk);
            }
            4 if n >= 8 => {
                let i = pos(rng, n - 7);
                let x = INTERESTING[rng.below(INTERESTING.len())];
                let width = [1usize, 2, 4, 8][rng.below(4)];
                v[i..i + width].copy_from_slice(&x.to_le_bytes()[..width]);
            }
            5 => {
                // Replace a run of ASCII digits (a JSON number, a shape) with another number.
                let starts: Vec<usize> = (0..n)
                    .filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_digit()))
                    .collect();
                if !starts.is_empty() {
                    let s = starts[rng.below(starts.len())];
                    let e = (s..n).find(|&i| !v[i].is_ascii_digit()).unwrap_or(n);
                    let text = match rng.below(3) {
                        0 => INTERESTING[rng.below(INTERESTING.len())].to_string(),
                        1 => format!("-{}", rng.below(1000)),
                        _ => ["1e39", "NaN", "0.5", "1e-45", "99999999999999999999"][rng.below(5)]
                            .to_string(),
                    };
                    v.splice(s..e, text.into_bytes());
                }
            }
            6 if n > 0 => v.truncate(rng.below(n)),
            7 if !corpus.is_empty() => {
                let other = &corpus[rng.below(corpus.len())];
                if !other.is_empty() && n > 0 {
                    let (a, b) = (rng.below(n), rng.below(other.len()));
                    v.truncate(a);
                    v.extend_from_slice(&other[b..]);
                }
            }
            _ => {
                let at = rng.below(n + 1);
                let x = rng.next_u64().to_le_bytes();
                v.splice(at..at, x[..1 + rng.below(8)].iter().copied());
            }
        }
    }
    v
}

/// The shape of an outcome: the error text with numbers and quoted names blanked, so that
/// "wrong shape 3" and "wrong shape 4" count as one behaviour.
pub fn outcome_class(r: &Result<(), String>) -> String {
    match r {
        Ok(()) => "ok".into(),
        Err(m) => {
            let mut out = String::new();
            let mut in_quote = false;
            for c in m.chars().take(160) {
                if c == '`' {
                    in_quote = !in_quote;
                    out.push('`');
                } else if !in_quote {
                    out.push(if c.is_ascii_digit() { '#' } else { c });
                }
            }
            out
        }
    }
}

#[derive(Debug, Default)]
pub struct FuzzReport {
    pub executions: usize,
    pub classes: usize,
    pub new_corpus: usize,
    pub crashes: Vec<(Vec<u8>, String)>,
    pub slowest: Duration,
}

/// Reads every file of `dir` (missing dir: nothing).
pub fn read_dir_inputs(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_file())
        .filter_map(|e| std::fs::read(e.path()).ok().map(|b| (e.path(), b)))
        .collect();
    v.sort();
    v
}

/// Runs `target` on its corpus (`corpus_dir` plus the built-in seeds), then on mutations
/// until `budget` executions or `time` has passed. New behaviours are saved to
/// `corpus_dir` when `save` is set. Panics are caught and reported, never propagated.
pub fn fuzz(
    target: Target,
    corpus_dir: &Path,
    seed: u64,
    budget: usize,
    time: Duration,
    save: bool,
) -> FuzzReport {
    let mut corpus: Vec<Vec<u8>> = target.builtin_seeds();
    corpus.extend(read_dir_inputs(corpus_dir).into_iter().map(|(_, b)| b));
    let mut seen = BTreeSet::new();
    let mut report = FuzzReport::default();
    let mut rng = Rng::new(seed);
    let started = Instant::now();
    let run = |input: &[u8], report: &mut FuzzReport| -> Option<String> {
        let t0 = Instant::now();
        let r = std::panic::catch_unwind(|| target.run(input));
        report.slowest = report.slowest.max(t0.elapsed());
        report.executions += 1;
        match r {
            Ok(r) => Some(outcome_class(&r)),
            Err(p) => {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "panic".into());
                report.crashes.push((input.to_vec(), msg));
                None
            }
        }
    };
    let _quiet = QuietPanics::on_this_thread();
    for input in corpus.clone() {
        if let Some(c) = run(&input, &mut report) {
            seen.insert(c);
        }
    }
    while report.executions < budget && started.elapsed() < time {
        let base = &corpus[rng.below(corpus.len())];
        let input = mutate(&mut rng, base, &corpus);
        if let Some(c) = run(&input, &mut report) {
            if seen.insert(c) {
                // The repository keeps a small corpus: short inputs, at most 64 per target.
                if save && input.len() < 16 << 10 && read_dir_inputs(corpus_dir).len() < 64 {
                    let _ = std::fs::create_dir_all(corpus_dir);
                    let _ =
                        std::fs::write(corpus_dir.join(format!("{:016x}", hash(&input))), &input);
                    report.new_corpus += 1;
                }
                corpus.push(input);
            }
        }
    }
    report.classes = seen.len();
    report
}

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}

/// Silences the panic hook on the fuzzing thread only: panics there are expected findings,
/// reported with their input, while the panics of other threads (other tests running in
/// parallel) still reach the hook that was installed before. The process-wide hook is
/// wrapped once and never swapped back and forth, so no thread's message is lost.
pub struct QuietPanics(());

impl QuietPanics {
    pub fn on_this_thread() -> QuietPanics {
        static WRAP: std::sync::Once = std::sync::Once::new();
        WRAP.call_once(|| {
            let previous = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                if !QUIET.with(Cell::get) {
                    previous(info);
                }
            }));
        });
        QUIET.with(|q| q.set(true));
        QuietPanics(())
    }
}

impl Drop for QuietPanics {
    fn drop(&mut self) {
        QUIET.with(|q| q.set(false));
    }
}

pub fn hash(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &x| {
        (h ^ x as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// The repository's fuzz folder (corpus, crashes).
pub fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}
