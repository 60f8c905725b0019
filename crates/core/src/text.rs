//! Free text on its way out: to a terminal, into a spreadsheet cell, or into
//! a command line a user may paste. Names, takes, notes and paths come from
//! users and file systems and may hold anything.

/// `s` with every control character (ESC, newline, tab, DEL, C1 controls...)
/// written as a visible escape (`\e`, `\n`, `\t`, `\u{9b}`), so stored text
/// can neither repaint a terminal nor break a table row or a one-line error.
pub fn terminal_safe(s: &str) -> String {
    if !s.chars().any(needs_escape) {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        match c {
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            '\u{1b}' => out.push_str("\\e"),
            c if needs_escape(c) => out.push_str(&format!("\\u{{{:x}}}", c as u32)),
            c => out.push(c),
        }
    }
    out
}

fn needs_escape(c: char) -> bool {
    c.is_control()
        // Bidirectional overrides and isolates reorder what a terminal shows.
        || matches!(c, '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}')
}

/// A CSV cell that a spreadsheet will not run as a formula: text starting
/// with `=`, `+`, `-`, `@`, tab or carriage return gets a leading `'`
/// (OWASP's advice on CSV injection). Numbers written by the program are not
/// passed through this.
pub fn csv_safe(s: &str) -> String {
    match s.chars().next() {
        Some('=' | '+' | '-' | '@' | '\t' | '\r') => format!("'{s}"),
        _ => s.to_string(),
    }
}

/// `s` as one POSIX shell word: as it is when it holds only safe characters,
/// else in single quotes (a `'` inside written `'\''`), so a hint pasted into
/// a shell runs no substitution and splits nowhere.
pub fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:=@%+,".contains(c));
    if safe {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator, so the random inputs repeat.
    fn next(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    fn random_text(state: &mut u64) -> String {
        let pool: Vec<char> = "a=+-@'\"$`\\;|&()<>*?!# \t\n\r\u{1b}\u{7f}\u{9b}\u{202e}é日[]{}~%"
            .chars()
            .collect();
        let n = (next(state) % 24) as usize;
        (0..n)
            .map(|_| pool[(next(state) % pool.len() as u64) as usize])
            .collect()
    }

    #[test]
    fn terminal_text_keeps_no_control_character_over_random_hostile_input() {
        let mut st = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..5000 {
            let s = random_text(&mut st);
            let t = terminal_safe(&s);
            assert!(!t.chars().any(needs_escape), "{s:?} -> {t:?}");
            // Plain text is left alone.
            if !s.chars().any(needs_escape) {
                assert_eq!(t, s);
            }
        }
        assert_eq!(terminal_safe("a\u{1b}[2Jb\nc"), "a\\e[2Jb\\nc");
    }

    #[test]
    fn csv_cells_never_start_a_formula() {
        let mut st = 42;
        for _ in 0..5000 {
            let s = random_text(&mut st);
            let c = csv_safe(&s);
            assert!(
                !c.starts_with(['=', '+', '-', '@', '\t', '\r']),
                "{s:?} -> {c:?}"
            );
            assert!(c.ends_with(&s));
        }
        assert_eq!(csv_safe("=HYPERLINK(\"x\")"), "'=HYPERLINK(\"x\")");
        assert_eq!(csv_safe("take 1"), "take 1");
    }

    /// Each quoted word, read back by a real `sh`, is the original text.
    #[test]
    fn shell_words_survive_a_real_shell_over_random_hostile_input() {
        let mut st = 7;
        let words: Vec<String> = (0..300)
            .map(|_| random_text(&mut st))
            .filter(|w| !w.contains('\0'))
            .collect();
        let script: String = words
            .iter()
            .map(|w| format!("printf '%s\\0' {}\n", shell_quote(w)))
            .collect();
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(&script)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let back: Vec<String> = String::from_utf8(out.stdout)
            .unwrap()
            .split('\0')
            .map(str::to_string)
            .collect();
        assert_eq!(&back[..words.len()], &words[..]);
        assert_eq!(shell_quote("$(touch pwned)"), "'$(touch pwned)'");
        assert_eq!(shell_quote("ana"), "ana");
    }
}
