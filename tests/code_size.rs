//! The house rules on size: no library or binary source file over 1,000 lines, no function
//! over 150 (`src/`, tests left out). Functions are found by their `fn` line and measured to
//! their closing brace, braces in strings, characters and comments ignored. Run with
//! `--nocapture` to see the largest file and functions.

use std::path::{Path, PathBuf};

const MAX_FILE_LINES: usize = 1000;
const MAX_FN_LINES: usize = 150;

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// A line with its comment, string and character literals blanked (the literal's quotes
/// kept), so that only code braces remain. `in_block` carries a `/* */` comment across
/// lines.
fn code_of(line: &str, in_block: &mut bool) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if *in_block {
            if c == '*' && next == Some('/') {
                *in_block = false;
                i += 1;
            }
        } else if c == '/' && next == Some('/') {
            break;
        } else if c == '/' && next == Some('*') {
            *in_block = true;
            i += 1;
        } else if c == '"' {
            out.push('"');
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                if chars[i] == '\\' {
                    i += 1;
                }
                i += 1;
            }
            out.push('"');
        } else if c == '\'' && chars.get(i + 2) == Some(&'\'') {
            // a character literal such as '{'
            i += 2;
        } else if c == '\'' && next == Some('\\') {
            // an escaped character literal: '\'', '\n', '\u{7f}'
            i += 3;
            while i < chars.len() && chars[i] != '\'' {
                i += 1;
            }
        } else {
            out.push(c);
        }
        i += 1;
    }
    out
}

/// Whether a code line starts a function item (`pub(crate) async fn name`, ...).
fn fn_name(code: &str) -> Option<&str> {
    let mut words = code.split_whitespace();
    loop {
        let w = words.next()?;
        match w {
            "pub" | "const" | "async" | "unsafe" | "extern" | "default" => {}
            w if w.starts_with("pub(") => {}
            "fn" => {
                let name = words.next()?;
                return Some(name.split(['(', '<']).next().unwrap_or(name));
            }
            _ => return None,
        }
    }
}

/// Every function of `text` as (name, first line, lines).
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let mut in_block = false;
    let code: Vec<String> = text.lines().map(|l| code_of(l, &mut in_block)).collect();
    let mut out = Vec::new();
    for (i, line) in code.iter().enumerate() {
        let Some(name) = fn_name(line) else { continue };
        let mut depth = 0i64;
        let mut opened = false;
        for (j, l) in code.iter().enumerate().skip(i) {
            for c in l.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if opened && depth <= 0 {
                out.push((name.to_string(), i + 1, j - i + 1));
                break;
            }
            if !opened && l.trim_end().ends_with(';') {
                break; // a declaration without a body (a trait's)
            }
        }
    }
    out
}

#[test]
fn no_file_over_1000_lines_and_no_function_over_150() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    rust_files(&root.join("metrics/src"), &mut files);
    files.sort();
    let mut too_long = Vec::new();
    let mut largest_file = (0, PathBuf::new());
    let mut largest_fns = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let rel = f.strip_prefix(root).unwrap().to_path_buf();
        let n = text.lines().count();
        if n > MAX_FILE_LINES {
            too_long.push(format!("{}: {n} lines", rel.display()));
        }
        if n > largest_file.0 {
            largest_file = (n, rel.clone());
        }
        for (name, line, len) in functions(&text) {
            if len > MAX_FN_LINES {
                too_long.push(format!("{}:{line}: fn {name}: {len} lines", rel.display()));
            }
            largest_fns.push((len, format!("{}:{line} {name}", rel.display())));
        }
    }
    largest_fns.sort_by(|a, b| b.cmp(a));
    println!(
        "{} files; largest {} ({} lines); longest functions:",
        files.len(),
        largest_file.1.display(),
        largest_file.0
    );
    for (len, at) in largest_fns.iter().take(5) {
        println!("  {len:4} {at}");
    }
    assert!(
        too_long.is_empty(),
        "over the limits:\n{}",
        too_long.join("\n")
    );
}

#[test]
fn functions_are_measured_to_their_closing_brace() {
    let text =
        "pub(crate) fn a(x: u8) -> u8 {\n    let s = \"}\"; // }\n    let c = '{';\n    x\n}\n\
                trait T {\n    fn declared(&self);\n}\nfn b() {}\n";
    let text = format!("{text}fn e() -> char {{\n    '\\''\n}}\n");
    assert_eq!(
        functions(&text),
        [
            ("a".to_string(), 1, 5),
            ("b".to_string(), 9, 1),
            ("e".to_string(), 10, 3)
        ]
    );
}
