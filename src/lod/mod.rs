//! Levels of detail for 3D models, laid out so that moving between them costs little.
//!
//! The pipeline: read a model ([`x3d`], [`import`] for OBJ and PLY) into [`Mesh`]es; for a
//! directory of hand-made LODs, [`align`] them so consecutive LODs share bytes; for a single mesh,
//! build a [`ProgressiveMesh`] and cut LODs from it at any ratio of faces; write each LOD back as
//! human-readable X3D and describe the set in an MPEG-DASH [`mpd`].
//!
//! Everything here is synchronous and I/O-free except the file readers in [`import`] and
//! [`model`].

pub mod align;
pub mod distance;
mod error;
pub mod generate;
pub mod import;
mod mesh;
pub mod model;
mod morton;
pub mod mpd;
pub mod number;
pub mod progressive;
mod vector;
pub mod x3d;

pub use error::LodError;
pub use mesh::Mesh;
pub use progressive::ProgressiveMesh;
