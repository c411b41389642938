//! Mutations of valid files for the readers' property tests: truncation, bit flips, bytes
//! inserted and zeroed, lines dropped, doubled and swapped, numbers replaced by NaN, infinities,
//! huge, negative or wrongly typed values. Seeded: case `i` of a reader is the same mutation
//! on every machine.

/// splitmix64: a small, seedable generator (tests only).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x5851_f42d_4c95_7f2d)
    }

    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Values a number of a text file is replaced by.
const ODD_VALUES: &[&str] = &[
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e999",
    "0",
    "-0",
    "-1",
    "1e-320",
    "18446744073709551616",
    "-9223372036854775809",
    "\"x\"",
    "true",
    "[]",
    "{}",
    "",
    "0x10",
];

/// The byte ranges of the numbers in a text.
fn number_spans(text: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let starts = text[i].is_ascii_digit()
            || (text[i] == b'-' && text.get(i + 1).is_some_and(u8::is_ascii_digit));
        let after_word = i > 0 && (text[i - 1].is_ascii_alphanumeric() || text[i - 1] == b'_');
        if starts && !after_word {
            let s = i;
            i += 1;
            while i < text.len()
                && (text[i].is_ascii_digit() || matches!(text[i], b'.' | b'e' | b'E' | b'-' | b'+'))
            {
                i += 1;
            }
            spans.push((s, i));
        } else {
            i += 1;
        }
    }
    spans
}

fn line_spans(text: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut s = 0;
    for (i, &b) in text.iter().enumerate() {
        if b == b'\n' {
            spans.push((s, i + 1));
            s = i + 1;
        }
    }
    if s < text.len() {
        spans.push((s, text.len()));
    }
    spans
}

/// A mutation of `valid` (a text file when `text`): one to three operators applied.
pub fn mutate(valid: &[u8], text: bool, rng: &mut Rng) -> Vec<u8> {
    let mut b = valid.to_vec();
    let rounds = 1 + rng.below(3);
    for _ in 0..rounds {
        let ops = if text { 9 } else { 6 };
        match rng.below(ops) {
            0 => {
                let at = rng.below(b.len() + 1);
                b.truncate(at);
            }
            1 => {
                for _ in 0..1 + rng.below(8) {
                    if !b.is_empty() {
                        let i = rng.below(b.len());
                        b[i] ^= 1 << rng.below(8);
                    }
                }
            }
            2 => {
                let at = rng.below(b.len() + 1);
                let n = 1 + rng.below(16);
                let junk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                b.splice(at..at, junk);
            }
            3 => {
                if !b.is_empty() {
                    let s = rng.below(b.len());
                    let e = (s + 1 + rng.below(64)).min(b.len());
                    let fill = if rng.below(2) == 0 { 0 } else { 0xff };
                    b[s..e].iter_mut().for_each(|x| *x = fill);
                }
            }
            4 => {
                // a region near the start or the end (headers, zip directories)
                if !b.is_empty() {
                    let near_end = rng.below(2) == 0;
                    let span = b.len().min(512);
                    let i = if near_end {
                        b.len() - 1 - rng.below(span)
                    } else {
                        rng.below(span)
                    };
                    b[i] = rng.next() as u8;
                }
            }
            5 => {
                if !b.is_empty() {
                    let s = rng.below(b.len());
                    let e = (s + 1 + rng.below(256)).min(b.len());
                    b.drain(s..e);
                }
            }
            6 => {
                let nums = number_spans(&b);
                if !nums.is_empty() {
                    let (s, e) = nums[rng.below(nums.len())];
                    let v = ODD_VALUES[rng.below(ODD_VALUES.len())].as_bytes().to_vec();
                    b.splice(s..e, v);
                }
            }
            7 => {
                let lines = line_spans(&b);
                if !lines.is_empty() {
                    let (s, e) = lines[rng.below(lines.len())];
                    if rng.below(2) == 0 {
                        b.drain(s..e);
                    } else {
                        let copy = b[s..e].to_vec();
                        b.splice(e..e, copy);
                    }
                }
            }
            _ => {
                let lines = line_spans(&b);
                if lines.len() >= 2 {
                    let i = rng.below(lines.len() - 1);
                    let (s1, e1) = lines[i];
                    let (s2, e2) = lines[i + 1];
                    let first = b[s1..e1].to_vec();
                    let second = b[s2..e2].to_vec();
                    let mut swapped = second;
                    swapped.extend(first);
                    b.splice(s1..e2, swapped);
                }
            }
        }
    }
    b
}

/// The outcome of a reader's property run.
#[derive(Debug, Default)]
pub struct Tally {
    pub cases: usize,
    pub accepted: usize,
    pub refused: usize,
    /// Refusals whose message names a place (a line, column, field, key, array or byte).
    pub placed: usize,
    pub slowest_ms: f64,
}

/// Runs `cases` mutations of `valid` through `read` (given the mutated bytes and the case
/// index; it returns the reader's error message, or `Ok` after checking what it read),
/// asserting that no case panics, none takes over `limit_ms`, and every refusal names
/// `file_name`. Prints the tally.
pub fn check_reader(
    reader: &str,
    valid: &[u8],
    text: bool,
    cases: usize,
    file_name: &str,
    limit_ms: f64,
    read: &mut dyn FnMut(&[u8], usize) -> Result<(), String>,
) -> Tally {
    let mut rng = Rng::new(reader.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    }));
    let mut t = Tally::default();
    let place_words = [
        "line", "column", "field", "key", "array", "byte", "offset", "row", "frame", "joint",
        "link", "tensor", "missing", "expected", "unknown", "at ", "invalid", "shape", "].",
        "proto",
    ];
    for case in 0..cases {
        let bytes = mutate(valid, text, &mut rng);
        let clock = std::time::Instant::now();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&bytes, case)));
        let ms = clock.elapsed().as_secs_f64() * 1e3;
        t.slowest_ms = t.slowest_ms.max(ms);
        t.cases += 1;
        let dump = || {
            let p = std::env::temp_dir().join(format!("wbumi-fuzz-{reader}-{case}.bin"));
            let _ = std::fs::write(&p, &bytes);
            p.display().to_string()
        };
        match outcome {
            Err(p) => {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                panic!(
                    "{reader}: case {case} panicked ({msg}); input kept in {}",
                    dump()
                );
            }
            Ok(Ok(())) => t.accepted += 1,
            Ok(Err(message)) => {
                t.refused += 1;
                assert!(
                    message.contains(file_name),
                    "{reader}: case {case}: the error does not name {file_name}: {message}; input kept in {}",
                    dump()
                );
                let lower = message.to_lowercase();
                // `file:LINE:COLUMN: ...` names the place too
                let at_line = message.split(file_name).nth(1).is_some_and(|rest| {
                    rest.starts_with(':') && rest[1..].starts_with(|c: char| c.is_ascii_digit())
                });
                if at_line || place_words.iter().any(|w| lower.contains(w)) {
                    t.placed += 1;
                } else if std::env::var("WBUMI_PROPERTY_SHOW").is_ok() {
                    eprintln!("{reader}: case {case}: no place named: {message}");
                }
            }
        }
        assert!(
            ms < limit_ms,
            "{reader}: case {case} took {ms:.0} ms (limit {limit_ms}); input kept in {}",
            dump()
        );
    }
    eprintln!(
        "{reader}: {} cases, {} accepted, {} refused ({} naming a place), slowest {:.1} ms",
        t.cases, t.accepted, t.refused, t.placed, t.slowest_ms
    );
    t
}
