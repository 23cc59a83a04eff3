//! How both binaries end on an error: one line on stderr, exit code 2.

/// Print `err` (its whole context chain, any multi-line message from a
/// dependency folded into one line) and exit with code 2.
pub fn exit_with(err: anyhow::Error) -> ! {
    let text = format!("{err:#}");
    let parts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    eprintln!("error: {}", parts.join(" "));
    std::process::exit(2);
}
