//! Typed errors of the data pipeline.

use std::path::PathBuf;

/// The help text for users without the Sweet Home 3D furniture libraries.
pub const SH3D_INSTALL_HINT: &str = "install Debian's furniture libraries with `apt-get install sweethome3d-furniture` \
(they go to /usr/share/sweethome3d/furniture), or without root: `apt-get download sweethome3d-furniture && \
dpkg -x sweethome3d-furniture_*.deb ROOT` and pass `--sh3d-dir ROOT/usr/share/sweethome3d/furniture`";

/// How to get Sweet Home 3D's jar (its default furniture catalog).
pub const SH3D_JAR_HINT: &str = "install it with `apt-get install sweethome3d` (it goes to \
/usr/share/sweethome3d/sweethome3d.jar), or without root and without its Java dependencies: \
`apt-get download sweethome3d && dpkg -x sweethome3d_*.deb ~/.cache/densepcr/sh3d/root`, or pass \
the jar's path";

/// Why reading, building or loading training data failed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// No Sweet Home 3D libraries where they were looked for.
    #[error("no Sweet Home 3D furniture libraries (*.sh3f) found in {searched}: {hint}", hint = SH3D_INSTALL_HINT)]
    Sh3dMissing {
        /// The folders searched, as text.
        searched: String,
    },
    /// Sweet Home 3D's jar is not where it was looked for.
    #[error("Sweet Home 3D's jar (its default furniture catalog) not found at {searched}: {hint}", hint = SH3D_JAR_HINT)]
    Sh3dJarMissing {
        /// The paths tried, as text.
        searched: String,
    },
    /// A zip archive (`.sh3f`) is unreadable or lacks an entry.
    #[error("{path}: {what}: {source}")]
    Zip {
        /// The archive.
        path: PathBuf,
        /// What was being read.
        what: String,
        /// The zip error.
        #[source]
        source: zip::result::ZipError,
    },
    /// A file that a model refers to is not there.
    #[error("{container}: no file `{path}`")]
    MissingFile {
        /// The archive or folder looked in.
        container: String,
        /// The path asked for.
        path: String,
    },
    /// A Java `.properties` file is malformed.
    #[error("properties line {line}: {reason}")]
    Properties {
        /// 1-based line where the logical line starts.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The file given as Sweet Home 3D's jar has no default catalog.
    #[error(
        "{path}: not Sweet Home 3D's jar (com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties): {reason}"
    )]
    NotSh3dJar {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A catalog entry is unusable.
    #[error("{library}: catalog entry #{index}: {reason}")]
    Catalog {
        /// The library file.
        library: String,
        /// The entry number `N` of `id#N`.
        index: u32,
        /// What is wrong.
        reason: String,
    },
    /// An OBJ file does not parse.
    #[error("{path}: OBJ: {source}")]
    Obj {
        /// The OBJ path.
        path: String,
        /// tobj's error.
        #[source]
        source: tobj::LoadError,
    },
    /// A mesh format this version does not read.
    #[error("{path}: not an OBJ file")]
    UnsupportedFormat {
        /// The mesh path.
        path: String,
    },
    /// A mesh has no usable surface.
    #[error("{what}: {reason}")]
    BadMesh {
        /// Which mesh.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// An image could not be decoded or encoded.
    #[error("{path}: image: {source}")]
    Image {
        /// The image path.
        path: String,
        /// The image error.
        #[source]
        source: image::ImageError,
    },
    /// JSON could not be written or parsed.
    #[error("{path}: JSON: {source}")]
    Json {
        /// The JSON path.
        path: PathBuf,
        /// The serde error.
        #[source]
        source: serde_json::Error,
    },
    /// A safetensors file could not be written or parsed.
    #[error("{path}: safetensors: {reason}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A NumPy `.npy` point cloud could not be read.
    #[error("{path}: npy: {reason}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A point op refused its input.
    #[error("point op: {0}")]
    Point(#[from] crate::PointError),
    /// An option is out of its domain.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// The option.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// The cache is inconsistent (a manifest entry disagrees with the split rule, a file is short…).
    #[error("cache {path}: {reason}")]
    Cache {
        /// The cache folder or file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A test-split model was asked for through a training API.
    #[error("model `{id}` is in the test split and may never be read for training")]
    TestSplitLeak {
        /// The model id.
        id: String,
    },
    /// Processing a model panicked (a bug or a pathological input); the build goes on without it.
    #[error("{id}: processing panicked: {message}")]
    Panicked {
        /// The model id.
        id: String,
        /// The panic message.
        message: String,
    },
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io { path: path.into(), source }
    }
}
