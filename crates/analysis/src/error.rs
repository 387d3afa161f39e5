//! What can go wrong in an analysis: each error names the file (and where it matters, the
//! field or value) it is about.

use std::path::PathBuf;

/// A figure's drawing failed (plotters' error, or the font): the source as plotters gives it.
pub type DrawError = Box<dyn std::error::Error + Send + Sync>;

/// An analysis that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The model file could not be read (the error names it).
    #[error(transparent)]
    Model(#[from] blindswitch_model::ModelFileError),
    /// The dataset could not be opened (the error names it).
    #[error(transparent)]
    Dataset(#[from] blindswitch_dataset::LoadError),
    /// The recording could not be read (the error names it).
    #[error(transparent)]
    Recording(#[from] blindswitch_recording::RecordingError),
    /// A recorded message did not decode as its topic's type.
    #[error("{path}: a message on {topic} does not decode")]
    Decode {
        /// The recording.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The decoder's error.
        source: blindswitch_schemas::DecodeError,
    },
    /// The model has no attention weights (variants I and II).
    #[error("{path}: variant {variant} has no attention to plot")]
    NoAttention {
        /// The model file.
        path: PathBuf,
        /// Its variant.
        variant: String,
    },
    /// The validation split has no demonstration of that index.
    #[error("--demo {index}: the validation split has {n} demonstrations")]
    NoSuchDemo {
        /// The index asked for.
        index: usize,
        /// Demonstrations in the split.
        n: usize,
    },
    /// The recording holds no policy outputs (not a closed-loop trial, or recorded without them).
    #[error("{path}: no policy outputs recorded")]
    NoPolicyOutputs {
        /// The recording.
        path: PathBuf,
    },
    /// The demonstrations folder could not be listed.
    #[error("cannot read the demonstrations folder {dir}")]
    DemosFolder {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The demonstrations folder holds no demonstration that reads.
    #[error("{dir}: no readable demonstrations (run `blindswitch collect --out {dir}`)")]
    NoDemos {
        /// The folder.
        dir: PathBuf,
    },
    /// No results database was given.
    #[error("no --level LEVEL=PATH given")]
    NoLevels,
    /// A level's results database could not be read.
    #[error("level {level}: cannot read {db}")]
    Results {
        /// The imperfection level.
        level: f64,
        /// The database.
        db: PathBuf,
        /// The store's error.
        source: blindswitch_results::store::StoreError,
    },
    /// A level's database has no trial of the protocol.
    #[error("level {level}: {db} has no trials of protocol {protocol:?}")]
    NoTrials {
        /// The imperfection level.
        level: f64,
        /// The database.
        db: PathBuf,
        /// The protocol asked for.
        protocol: String,
    },
    /// A figure could not be drawn or written.
    #[error("{png}: cannot draw the figure")]
    Plot {
        /// The PNG file.
        png: PathBuf,
        /// What plotters (or the font) said.
        source: DrawError,
    },
}

impl AnalysisError {
    /// Whether the person who asked is to blame (a file missing, of the wrong kind or wrong
    /// inside; an argument that names nothing there is), rather than the machine: the command
    /// line exits 2 for these, as for any bad input.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, Self::Plot { .. })
    }

    /// A [`AnalysisError::Plot`] for `png`.
    pub(crate) fn plot(png: &std::path::Path) -> impl FnOnce(DrawError) -> Self + '_ {
        move |source| Self::Plot { png: png.to_owned(), source }
    }
}
