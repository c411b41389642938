//! Reading input files: text whose invalid UTF-8 is located by its byte offset, so that
//! every reader's error names the place as well as the file.

use std::io;
use std::path::Path;

/// The file's text; a file that is not UTF-8 fails with the offset of the first bad byte.
pub fn read_text(path: &Path) -> io::Result<String> {
    let bytes = std::fs::read(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("not UTF-8 text: invalid byte at offset {at} (line {line})"),
        )
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn invalid_utf8_is_located() {
        let p = std::env::temp_dir().join(format!("wbumi-files-{}.txt", std::process::id()));
        std::fs::write(&p, b"ab\ncd\xffe").unwrap();
        let e = super::read_text(&p).unwrap_err().to_string();
        assert_eq!(e, "not UTF-8 text: invalid byte at offset 5 (line 2)");
        std::fs::write(&p, "ok\n").unwrap();
        assert_eq!(super::read_text(&p).unwrap(), "ok\n");
        let _ = std::fs::remove_file(&p);
    }
}
