//! One look for every long command's progress bar (hidden when stderr is not a terminal).

/// A bar of `len` steps labelled `prefix`, with elapsed time and a message slot.
pub fn bar(len: usize, prefix: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>12} {elapsed_precise} [{bar:30}] {pos}/{len} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(prefix.to_owned());
    bar
}
