//! The MPEG-DASH Media Presentation Description (MPD, ISO/IEC 23009-1) that lists a model's levels
//! of detail, so that a client can choose between them the way a video player chooses a bitrate.
//!
//! One MPD describes one model:
//!
//! - `MPD`, with `id` the model id, `type="static"` (the set of LODs does not change while a
//!   client uses it), `profiles="urn:mpeg:dash:profile:full:2011"` (the full profile is the one
//!   that does not restrict the segment format; the on-demand and live profiles require ISO BMFF
//!   or MPEG-2 TS segments, and ours are X3D files), and the two durations a static MPD needs:
//!   `minBufferTime`, which the schema requires, and `mediaPresentationDuration`, which the
//!   standard requires when no Period has a duration and DASH-IF's conformance rules require of
//!   every static MPD. Both are one second, the nominal time the bandwidth below refers to.
//! - `ProgramInformation/Title`, the model's title, if it has one.
//! - One `Period` holding one `AdaptationSet` with `mimeType="model/x3d+xml"`. (`contentType` is
//!   left out: the schema lists `text`, `image`, `audio`, `video`, `application` and `font`, and a
//!   model is none of them.)
//! - One `Representation` per LOD, each a single segment (no `SegmentBase`, `SegmentList` or
//!   `SegmentTemplate`, so the whole file at `BaseURL` is the segment):
//!   - `id`: the LOD's id, unique in the MPD and without white space (the schema's
//!     `StringNoWhitespaceType`);
//!   - `bandwidth`: bits per second. [`Representation::for_mesh`] sets it to eight times the
//!     file size, the rate at which the whole LOD arrives within the one-second `minBufferTime`,
//!     so that a client comparing bandwidths compares download costs. The schema types it
//!     `xs:unsignedInt`, so [`Manifest::to_xml`] writes at most 4,294,967,295;
//!   - `qualityRanking`: in DASH a *lower* value means *higher* quality (ISO/IEC 23009-1,
//!     Representation semantics). So the LOD with the most faces gets 1, the next 2, and so on;
//!     [`Manifest::rank_by_faces`] assigns exactly that;
//!   - a `SupplementalProperty` with `schemeIdUri="urn:tower-delta:lod:2026"` and
//!     `value="faces=F,vertices=V,bytes=B"`: the size of the mesh and of its file, for a client
//!     that budgets triangles rather than bits. A descriptor is the schema's own extension
//!     point: it needs no foreign namespace, every DASH parser reads or skips it, and as a
//!     *supplemental* (not essential) property it tells a client that does not know the scheme
//!     that it may still use the Representation;
//!   - `BaseURL`: where the LOD file is, usually relative to the MPD's own URL.
//!
//! Strings come from users, so they are escaped: `&`, `<`, `>` and `"` as entities, and tab,
//! line feed and carriage return as character references, so that an attribute value survives
//! XML's attribute-value normalisation unchanged. Characters XML 1.0 cannot carry at all (most
//! C0 controls, U+FFFE, U+FFFF) are written as U+FFFD, so the output is always well-formed;
//! [`Manifest::validate`] reports them instead.
//!
//! ```
//! use tower_delta::lod::mpd::{Manifest, Representation};
//!
//! let full = Representation::new("full", "asteroid/full.x3d", 9_437_184);
//! let full = Representation { faces: 327_680, vertices: 163_842, ..full };
//! let half = Representation::new("half", "asteroid/half.x3d", 4_718_592);
//! let half = Representation { faces: 163_840, vertices: 81_922, ..half };
//! let mut manifest = Manifest::new("asteroid").title("Asteroid").representation(half).representation(full);
//! manifest.rank_by_faces();
//! assert_eq!(manifest.representations()[1].quality_ranking, 1, "the most faces rank first");
//!
//! let xml = manifest.to_xml();
//! assert!(xml.contains(r#"<Representation id="full" bandwidth="75497472" qualityRanking="1">"#));
//! assert!(xml.contains(r#"value="faces=327680,vertices=163842,bytes=9437184""#));
//! assert_eq!(Manifest::parse(&xml)?, manifest);
//! # Ok::<(), tower_delta::lod::LodError>(())
//! ```

use std::borrow::Cow;
use std::collections::HashSet;

use quick_xml::XmlVersion;
use quick_xml::events::{BytesRef, BytesStart, Event};
use quick_xml::name::{Namespace, ResolveResult};
use quick_xml::reader::NsReader;

use super::{LodError, Mesh};

/// The MPD namespace, `urn:mpeg:dash:schema:mpd:2011` (the namespace of every edition so far).
///
/// ```
/// assert!(tower_delta::lod::mpd::NAMESPACE.starts_with("urn:mpeg:dash:schema:mpd:"));
/// ```
pub const NAMESPACE: &str = "urn:mpeg:dash:schema:mpd:2011";

/// The DASH profile our MPDs claim: the full profile, which constrains no segment format.
///
/// ```
/// assert_eq!(tower_delta::lod::mpd::PROFILE, "urn:mpeg:dash:profile:full:2011");
/// ```
pub const PROFILE: &str = "urn:mpeg:dash:profile:full:2011";

/// The MIME type of the LOD files, on the `AdaptationSet`.
///
/// ```
/// assert_eq!(tower_delta::lod::mpd::MIME_TYPE, "model/x3d+xml");
/// ```
pub const MIME_TYPE: &str = "model/x3d+xml";

/// The `schemeIdUri` of the `SupplementalProperty` that carries a LOD's face, vertex and byte
/// counts.
///
/// ```
/// let xml = tower_delta::lod::mpd::Manifest::new("m")
///     .representation(tower_delta::lod::mpd::Representation::new("a", "a.x3d", 10))
///     .to_xml();
/// assert!(xml.contains(tower_delta::lod::mpd::LOD_SCHEME));
/// ```
pub const LOD_SCHEME: &str = "urn:tower-delta:lod:2026";

/// The nominal presentation duration and minimum buffer time, in the `xs:duration` syntax.
const NOMINAL_DURATION: &str = "PT1S";

/// A model's levels of detail, as one MPEG-DASH MPD.
///
/// ```
/// use tower_delta::lod::mpd::{Manifest, Representation};
///
/// let mut manifest = Manifest::new("torus-knot");
/// manifest.push(Representation::new("lod0", "torus-knot/lod0.x3d", 1_000));
/// assert_eq!(manifest.model_id(), "torus-knot");
/// assert_eq!(manifest.title_text(), None);
/// assert_eq!(manifest.representations().len(), 1);
/// ```
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Manifest {
    model_id: String,
    title: Option<String>,
    representations: Vec<Representation>,
}

/// One level of detail: one DASH `Representation`.
///
/// ```
/// use tower_delta::lod::mpd::Representation;
///
/// let lod = Representation {
///     id: "lod1".into(),
///     base_url: "lod1.x3d".into(),
///     bandwidth: 800_000,
///     quality_ranking: 2,
///     faces: 50_000,
///     vertices: 25_002,
///     bytes: 100_000,
/// };
/// let same = Representation::new("lod1", "lod1.x3d", 100_000);
/// assert_eq!(lod, Representation { faces: 50_000, vertices: 25_002, quality_ranking: 2, ..same });
/// ```
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct Representation {
    /// The `id`: unique within the MPD, non-empty, no white space.
    pub id: String,
    /// The `BaseURL`: where the LOD file is, usually relative to the MPD. No white space
    /// (percent-encode it).
    pub base_url: String,
    /// The `bandwidth`, in bits per second. The schema allows at most `u32::MAX`.
    pub bandwidth: u64,
    /// The `qualityRanking`: 1 is the best (most detailed) LOD, larger is coarser.
    pub quality_ranking: u32,
    /// Faces of the LOD's mesh.
    pub faces: u64,
    /// Vertices of the LOD's mesh.
    pub vertices: u64,
    /// Size of the LOD file in bytes.
    pub bytes: u64,
}

impl Representation {
    /// A LOD of `bytes` bytes at `base_url`, with the bandwidth that fetches it within the MPD's
    /// one-second `minBufferTime` (eight bits per byte), no face or vertex counts yet, and quality
    /// ranking 1 (until [`Manifest::rank_by_faces`] ranks it against the others).
    ///
    /// ```
    /// let lod = tower_delta::lod::mpd::Representation::new("lod0", "lod0.x3d", 1_000);
    /// assert_eq!((lod.bandwidth, lod.quality_ranking, lod.faces), (8_000, 1, 0));
    /// ```
    pub fn new(id: impl Into<String>, base_url: impl Into<String>, bytes: u64) -> Self {
        Self {
            id: id.into(),
            base_url: base_url.into(),
            bandwidth: bytes.saturating_mul(8),
            quality_ranking: 1,
            faces: 0,
            vertices: 0,
            bytes,
        }
    }

    /// Like [`Representation::new`], with the face and vertex counts taken from the LOD's mesh.
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, mpd::Representation};
    ///
    /// let mesh = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
    /// let lod = Representation::for_mesh("tri", "tri.x3d", &mesh, 300);
    /// assert_eq!((lod.faces, lod.vertices, lod.bandwidth), (1, 3, 2_400));
    /// ```
    pub fn for_mesh(id: impl Into<String>, base_url: impl Into<String>, mesh: &Mesh, bytes: u64) -> Self {
        Self { faces: mesh.face_count() as u64, vertices: mesh.vertex_count() as u64, ..Self::new(id, base_url, bytes) }
    }
}

impl Manifest {
    /// An MPD for the model `model_id`, with no title and no representations yet.
    ///
    /// ```
    /// let manifest = tower_delta::lod::mpd::Manifest::new("asteroid");
    /// assert!(manifest.representations().is_empty());
    /// ```
    pub fn new(model_id: impl Into<String>) -> Self {
        Self { model_id: model_id.into(), title: None, representations: Vec::new() }
    }

    /// Sets the title, written as `ProgramInformation/Title`.
    ///
    /// ```
    /// let manifest = tower_delta::lod::mpd::Manifest::new("asteroid").title("A rocky asteroid");
    /// assert_eq!(manifest.title_text(), Some("A rocky asteroid"));
    /// assert!(manifest.to_xml().contains("<Title>A rocky asteroid</Title>"));
    /// ```
    pub fn title(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// Adds a representation (builder form of [`Manifest::push`]).
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    /// let manifest = Manifest::new("m").representation(Representation::new("a", "a.x3d", 1));
    /// assert_eq!(manifest.representations()[0].id, "a");
    /// ```
    pub fn representation(mut self, representation: Representation) -> Self {
        self.push(representation);
        self
    }

    /// Adds a representation. They are written in the order they were added.
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    /// let mut manifest = Manifest::new("m");
    /// manifest.push(Representation::new("a", "a.x3d", 1));
    /// manifest.push(Representation::new("b", "b.x3d", 1));
    /// assert_eq!(manifest.representations()[1].id, "b");
    /// ```
    pub fn push(&mut self, representation: Representation) {
        self.representations.push(representation);
    }

    /// The model id, written as `MPD@id`.
    ///
    /// ```
    /// assert_eq!(tower_delta::lod::mpd::Manifest::new("asteroid").model_id(), "asteroid");
    /// ```
    pub fn model_id(&self) -> &str {
        &self.model_id
    }

    /// The title, if one was set.
    ///
    /// ```
    /// use tower_delta::lod::mpd::Manifest;
    /// assert_eq!(Manifest::new("m").title_text(), None);
    /// assert_eq!(Manifest::new("m").title("T").title_text(), Some("T"));
    /// ```
    pub fn title_text(&self) -> Option<&str> {
        self.title.as_deref()
    }

    /// The representations, in order.
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    /// let manifest = Manifest::new("m").representation(Representation::new("a", "a.x3d", 1));
    /// assert_eq!(manifest.representations().len(), 1);
    /// ```
    pub fn representations(&self) -> &[Representation] {
        &self.representations
    }

    /// Sets every `quality_ranking` from the face counts: the most faces get 1, the next distinct
    /// count 2, and so on; equal face counts share a rank. The order of the representations is
    /// kept.
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    ///
    /// let lod = |id: &str, faces| Representation { faces, ..Representation::new(id, format!("{id}.x3d"), 1) };
    /// let mut manifest = Manifest::new("m")
    ///     .representation(lod("low", 10))
    ///     .representation(lod("high", 1000))
    ///     .representation(lod("mid", 100));
    /// manifest.rank_by_faces();
    /// let ranks: Vec<u32> = manifest.representations().iter().map(|r| r.quality_ranking).collect();
    /// assert_eq!(ranks, [3, 1, 2]);
    /// ```
    pub fn rank_by_faces(&mut self) {
        let mut counts: Vec<u64> = self.representations.iter().map(|r| r.faces).collect();
        counts.sort_unstable_by(|a, b| b.cmp(a));
        counts.dedup();
        for r in &mut self.representations {
            let better = counts.partition_point(|&c| c > r.faces);
            r.quality_ranking = u32::try_from(better + 1).unwrap_or(u32::MAX);
        }
    }

    /// Checks what the schema and DASH require and [`Manifest::to_xml`] does not enforce: a
    /// non-empty model id, at least one representation, ids that are non-empty, free of white
    /// space and unique, base URLs that are non-empty and free of white space, bandwidths that
    /// fit `xs:unsignedInt`, and no character that XML 1.0 cannot carry.
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    ///
    /// let ok = Manifest::new("m").representation(Representation::new("a", "a.x3d", 1));
    /// assert!(ok.validate().is_ok());
    /// let spaced = Manifest::new("m").representation(Representation::new("lod 0", "a.x3d", 1));
    /// assert!(spaced.validate().is_err());
    /// let twice = ok.clone().representation(Representation::new("a", "b.x3d", 1));
    /// assert!(twice.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<(), LodError> {
        if self.model_id.is_empty() {
            return Err(invalid("the model id is empty".into()));
        }
        check_chars("the model id", &self.model_id)?;
        if let Some(title) = &self.title {
            check_chars("the title", title)?;
        }
        if self.representations.is_empty() {
            return Err(invalid(format!("model {:?} has no representations", self.model_id)));
        }
        let mut ids = HashSet::with_capacity(self.representations.len());
        for r in &self.representations {
            if r.id.is_empty() || r.id.contains(char::is_whitespace) {
                return Err(invalid(format!("representation id {:?} is empty or contains white space", r.id)));
            }
            check_chars("a representation id", &r.id)?;
            if !ids.insert(r.id.as_str()) {
                return Err(invalid(format!("representation id {:?} is used twice", r.id)));
            }
            if r.base_url.is_empty() || r.base_url.contains(char::is_whitespace) {
                return Err(invalid(format!(
                    "representation {:?}: base URL {:?} is empty or contains white space (percent-encode it)",
                    r.id, r.base_url
                )));
            }
            check_chars("a base URL", &r.base_url)?;
            if r.bandwidth > u64::from(u32::MAX) {
                return Err(invalid(format!(
                    "representation {:?}: bandwidth {} bit/s is over the schema's limit of {}",
                    r.id,
                    r.bandwidth,
                    u32::MAX
                )));
            }
        }
        Ok(())
    }

    /// The MPD as an XML document (UTF-8, with an XML declaration, indented two spaces).
    ///
    /// It is written as given: call [`Manifest::validate`] first to catch what DASH would reject.
    /// A bandwidth above `u32::MAX` is written as `u32::MAX`, the schema's maximum.
    ///
    /// ```
    /// use tower_delta::lod::mpd::{Manifest, Representation};
    ///
    /// let xml = Manifest::new("m").representation(Representation::new("a&b", "a.x3d?x=1&y=\"2\"", 1)).to_xml();
    /// assert!(xml.starts_with(r#"<?xml version="1.0" encoding="UTF-8"?>"#));
    /// assert!(xml.contains(r#"<Representation id="a&amp;b""#));
    /// assert!(xml.contains("<BaseURL>a.x3d?x=1&amp;y=&quot;2&quot;</BaseURL>"));
    /// ```
    pub fn to_xml(&self) -> String {
        let mut out = String::with_capacity(512 + 320 * self.representations.len());
        out.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        out.push_str("<MPD xmlns=\"");
        out.push_str(NAMESPACE);
        out.push('"');
        push_attribute(&mut out, "id", &self.model_id);
        push_attribute(&mut out, "type", "static");
        push_attribute(&mut out, "profiles", PROFILE);
        push_attribute(&mut out, "minBufferTime", NOMINAL_DURATION);
        push_attribute(&mut out, "mediaPresentationDuration", NOMINAL_DURATION);
        out.push_str(">\n");
        if let Some(title) = &self.title {
            out.push_str("  <ProgramInformation>\n    <Title>");
            push_escaped(&mut out, title, false);
            out.push_str("</Title>\n  </ProgramInformation>\n");
        }
        out.push_str("  <Period>\n    <AdaptationSet");
        push_attribute(&mut out, "mimeType", MIME_TYPE);
        out.push_str(">\n");
        for r in &self.representations {
            out.push_str("      <Representation");
            push_attribute(&mut out, "id", &r.id);
            push_attribute(&mut out, "bandwidth", &r.bandwidth.min(u64::from(u32::MAX)).to_string());
            push_attribute(&mut out, "qualityRanking", &r.quality_ranking.to_string());
            // The schema's sequence puts descriptors (from RepresentationBaseType) before BaseURL.
            out.push_str(">\n        <SupplementalProperty");
            push_attribute(&mut out, "schemeIdUri", LOD_SCHEME);
            push_attribute(&mut out, "value", &format!("faces={},vertices={},bytes={}", r.faces, r.vertices, r.bytes));
            out.push_str("/>\n        <BaseURL>");
            push_escaped(&mut out, &r.base_url, false);
            out.push_str("</BaseURL>\n      </Representation>\n");
        }
        out.push_str("    </AdaptationSet>\n  </Period>\n</MPD>\n");
        out
    }

    /// Reads an MPD written by [`Manifest::to_xml`] back.
    ///
    /// Elements are matched by namespace and name, so prefixes and foreign elements are fine.
    /// Every `Representation` of every `AdaptationSet` (which must have `mimeType="model/x3d+xml"`)
    /// is read; each needs an `id`, a `bandwidth`, a `qualityRanking`, a `BaseURL` (the first one
    /// counts) and our `SupplementalProperty`. The result must pass [`Manifest::validate`].
    ///
    /// # Errors
    /// [`LodError::Xml`] if the document is not well-formed; [`LodError::Mpd`] if it is not
    /// one of our MPDs or lacks something above.
    ///
    /// ```
    /// use tower_delta::lod::{LodError, mpd::Manifest};
    ///
    /// assert!(matches!(Manifest::parse("<MPD"), Err(LodError::Xml { .. })));
    /// assert!(matches!(Manifest::parse("<html/>"), Err(LodError::Mpd(_))));
    /// ```
    pub fn parse(xml: &str) -> Result<Manifest, LodError> {
        let mut parser = Parser::default();
        let mut reader = NsReader::from_str(xml);
        loop {
            let (ours, event) = match reader.read_resolved_event() {
                Ok((namespace, event)) => {
                    (matches!(namespace, ResolveResult::Bound(Namespace(ns)) if ns == NAMESPACE), event)
                }
                Err(e) => return Err(xml_error(e, &reader)),
            };
            match event {
                Event::Decl(decl) => parser.version = decl.xml_version().map_err(|e| xml_error(e, &reader))?,
                Event::Start(start) => parser.open(ours, &start, false).map_err(|e| e.at(&reader))?,
                Event::Empty(start) => parser.open(ours, &start, true).map_err(|e| e.at(&reader))?,
                Event::End(_) => parser.close().map_err(|e| e.at(&reader))?,
                Event::Text(text) => parser.text(&text.xml_content(parser.version)),
                Event::CData(data) => parser.text(&data.xml_content(parser.version)),
                Event::GeneralRef(reference) => {
                    let resolved = resolve_reference(&reference).map_err(|e| e.at(&reader))?;
                    parser.text(&resolved);
                }
                Event::Eof => break,
                Event::Comment(_) | Event::PI(_) | Event::DocType(_) => {}
            }
        }
        let manifest = parser.finish(xml.len())?;
        manifest.validate()?;
        Ok(manifest)
    }
}

/// What an open element is, as far as reading our MPDs goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Node {
    Mpd,
    ProgramInformation,
    Title,
    Period,
    AdaptationSet,
    Representation,
    BaseUrl,
    /// Anything else: foreign elements, other descriptors, DASH elements we do not use.
    Other,
}

/// A `Representation` being read.
#[derive(Default)]
struct Partial {
    id: Option<String>,
    bandwidth: Option<u64>,
    quality_ranking: Option<u32>,
    /// Faces, vertices, bytes.
    counts: Option<(u64, u64, u64)>,
    base_url: Option<String>,
}

/// The state of [`Manifest::parse`] between events.
#[derive(Default)]
struct Parser {
    version: XmlVersion,
    open: Vec<Node>,
    manifest: Option<Manifest>,
    /// Whether the root element has been closed: anything after it is an error.
    done: bool,
    representation: Option<Partial>,
    /// The text of the `Title` or `BaseURL` being read.
    text: String,
}

/// An error found while reading, before it is given the reader's position.
enum ParseError {
    /// The document is XML, but not one of our MPDs.
    Manifest(String),
    /// The document is not well-formed (from quick-xml).
    Xml(quick_xml::Error),
}

impl ParseError {
    fn at<R>(self, reader: &NsReader<R>) -> LodError {
        match self {
            ParseError::Manifest(message) => invalid(message),
            ParseError::Xml(e) => xml_error(e, reader),
        }
    }
}

impl From<quick_xml::Error> for ParseError {
    fn from(e: quick_xml::Error) -> Self {
        ParseError::Xml(e)
    }
}

impl From<quick_xml::events::attributes::AttrError> for ParseError {
    fn from(e: quick_xml::events::attributes::AttrError) -> Self {
        ParseError::Xml(e.into())
    }
}

impl Parser {
    fn open(&mut self, ours: bool, start: &BytesStart<'_>, empty: bool) -> Result<(), ParseError> {
        // Lookups below stop at the attribute they want; this pass finds malformed values and
        // duplicate names anywhere in the tag, which make the document not well-formed.
        for attribute in start.attributes() {
            attribute?.normalized_value(self.version)?;
        }
        let name = start.local_name();
        let parent = self.open.last().copied();
        let node = match (parent, ours, name.as_ref()) {
            (None, _, _) if self.done => {
                return Err(ParseError::Manifest("an element follows the end of <MPD>".into()));
            }
            (None, true, "MPD") => {
                self.read_mpd(start)?;
                Node::Mpd
            }
            (None, _, other) => {
                return Err(ParseError::Manifest(format!(
                    "the root element must be <MPD> in namespace {NAMESPACE}, not <{other}>"
                )));
            }
            (Some(Node::Mpd), true, "ProgramInformation") => Node::ProgramInformation,
            (Some(Node::ProgramInformation), true, "Title") => {
                self.text.clear();
                Node::Title
            }
            (Some(Node::Mpd), true, "Period") => Node::Period,
            (Some(Node::Period), true, "AdaptationSet") => {
                let mime = self.attribute(start, "mimeType")?;
                if mime.as_deref() != Some(MIME_TYPE) {
                    return Err(ParseError::Manifest(format!(
                        "an AdaptationSet has mimeType {mime:?}, not {MIME_TYPE:?}"
                    )));
                }
                Node::AdaptationSet
            }
            (Some(Node::AdaptationSet), true, "Representation") => {
                self.read_representation(start)?;
                Node::Representation
            }
            (Some(Node::Representation), true, "SupplementalProperty") => {
                if self.attribute(start, "schemeIdUri")?.as_deref() == Some(LOD_SCHEME) {
                    let value = self.attribute(start, "value")?.unwrap_or_default();
                    let counts = parse_counts(&value)?;
                    if let Some(r) = &mut self.representation {
                        r.counts = Some(counts);
                    }
                }
                Node::Other
            }
            (Some(Node::Representation), true, "BaseURL") => {
                self.text.clear();
                Node::BaseUrl
            }
            (Some(_), _, _) => Node::Other,
        };
        self.open.push(node);
        if empty { self.close() } else { Ok(()) }
    }

    fn close(&mut self) -> Result<(), ParseError> {
        match self.open.pop() {
            Some(Node::Mpd) => self.done = true,
            Some(Node::Title) => {
                if let Some(manifest) = &mut self.manifest {
                    manifest.title.get_or_insert_with(|| std::mem::take(&mut self.text));
                }
            }
            Some(Node::BaseUrl) => {
                if let Some(r) = &mut self.representation {
                    // xs:anyURI collapses white space, so the surrounding white space is not part
                    // of the URL.
                    r.base_url.get_or_insert_with(|| self.text.trim().to_owned());
                }
            }
            Some(Node::Representation) => self.finish_representation()?,
            Some(_) | None => {}
        }
        Ok(())
    }

    fn text(&mut self, text: &str) {
        if matches!(self.open.last(), Some(Node::Title | Node::BaseUrl)) {
            self.text.push_str(text);
        }
    }

    /// The manifest, once the input (of `len` bytes) has ended.
    fn finish(self, len: usize) -> Result<Manifest, LodError> {
        match self.manifest {
            Some(manifest) if self.done => Ok(manifest),
            // Not well-formed rather than not ours: the document ends with elements open.
            Some(_) => Err(LodError::Xml { position: len as u64, message: "the document ends inside <MPD>".into() }),
            None => Err(invalid("the document has no root element".into())),
        }
    }

    fn read_mpd(&mut self, start: &BytesStart<'_>) -> Result<(), ParseError> {
        let Some(id) = self.attribute(start, "id")? else {
            return Err(ParseError::Manifest("<MPD> has no id (the model id)".into()));
        };
        if let Some(kind) = self.attribute(start, "type")?
            && kind != "static"
        {
            return Err(ParseError::Manifest(format!("type is {kind:?}; a model's LODs are \"static\"")));
        }
        self.manifest = Some(Manifest::new(id));
        Ok(())
    }

    fn read_representation(&mut self, start: &BytesStart<'_>) -> Result<(), ParseError> {
        let number = |name: &str, value: Option<String>| -> Result<Option<u64>, ParseError> {
            value.map(|v| parse_number(name, &v)).transpose()
        };
        let id = self.attribute(start, "id")?;
        let bandwidth = number("bandwidth", self.attribute(start, "bandwidth")?)?;
        let quality_ranking = number("qualityRanking", self.attribute(start, "qualityRanking")?)?
            .map(|q| {
                u32::try_from(q).map_err(|_| ParseError::Manifest(format!("qualityRanking {q} is over {}", u32::MAX)))
            })
            .transpose()?;
        self.representation = Some(Partial { id, bandwidth, quality_ranking, ..Partial::default() });
        Ok(())
    }

    fn finish_representation(&mut self) -> Result<(), ParseError> {
        let Some(partial) = self.representation.take() else { return Ok(()) };
        let Some(id) = partial.id else {
            return Err(ParseError::Manifest("a Representation has no id".into()));
        };
        let missing = |what: &str| ParseError::Manifest(format!("Representation {id:?} has no {what}"));
        let bandwidth = partial.bandwidth.ok_or_else(|| missing("bandwidth"))?;
        let quality_ranking = partial.quality_ranking.ok_or_else(|| missing("qualityRanking"))?;
        let base_url = partial.base_url.ok_or_else(|| missing("BaseURL"))?;
        let (faces, vertices, bytes) =
            partial.counts.ok_or_else(|| missing(&format!("SupplementalProperty with schemeIdUri {LOD_SCHEME:?}")))?;
        if let Some(manifest) = &mut self.manifest {
            manifest.push(Representation { id, base_url, bandwidth, quality_ranking, faces, vertices, bytes });
        }
        Ok(())
    }

    /// The normalised value of the unprefixed attribute `name`, if present.
    fn attribute(&self, start: &BytesStart<'_>, name: &str) -> Result<Option<String>, ParseError> {
        for attribute in start.attributes() {
            let attribute = attribute?;
            if attribute.key.as_ref() == name {
                return Ok(Some(attribute.normalized_value(self.version)?.into_owned()));
            }
        }
        Ok(None)
    }
}

/// Reads `faces=F,vertices=V,bytes=B` (in any order; unknown keys are skipped, so later versions
/// can add some).
fn parse_counts(value: &str) -> Result<(u64, u64, u64), ParseError> {
    let (mut faces, mut vertices, mut bytes) = (None, None, None);
    for item in value.split(',') {
        let Some((key, number)) = item.split_once('=') else {
            return Err(ParseError::Manifest(format!("LOD property {value:?}: {item:?} is not key=number")));
        };
        let slot = match key.trim() {
            "faces" => &mut faces,
            "vertices" => &mut vertices,
            "bytes" => &mut bytes,
            _ => continue,
        };
        if slot.replace(parse_number(key.trim(), number)?).is_some() {
            return Err(ParseError::Manifest(format!("LOD property {value:?} gives {} twice", key.trim())));
        }
    }
    match (faces, vertices, bytes) {
        (Some(f), Some(v), Some(b)) => Ok((f, v, b)),
        _ => Err(ParseError::Manifest(format!("LOD property {value:?} needs faces, vertices and bytes"))),
    }
}

/// An unsigned decimal, with the surrounding white space XML Schema's integer types allow.
fn parse_number(what: &str, text: &str) -> Result<u64, ParseError> {
    // `u64::from_str` takes ASCII digits with an optional `+`: xs:unsignedInt's lexical space.
    text.trim().parse().map_err(|_| ParseError::Manifest(format!("{what} {text:?} is not an unsigned integer")))
}

/// The text an entity or character reference in content stands for. Only the five predefined
/// entities exist without a DTD, and ours have none.
fn resolve_reference(reference: &BytesRef<'_>) -> Result<Cow<'static, str>, ParseError> {
    if let Some(c) = reference.resolve_char_ref()? {
        return Ok(Cow::Owned(c.to_string()));
    }
    match quick_xml::escape::resolve_predefined_entity(reference) {
        Some(text) => Ok(Cow::Borrowed(text)),
        None => Err(ParseError::Manifest(format!("unknown entity &{};", &**reference))),
    }
}

fn xml_error<R>(e: quick_xml::Error, reader: &NsReader<R>) -> LodError {
    // A syntax error is reported where its markup starts; anything else where reading stopped.
    let position = match &e {
        quick_xml::Error::Syntax(_) | quick_xml::Error::IllFormed(_) => reader.error_position(),
        _ => reader.buffer_position(),
    };
    LodError::Xml { position, message: e.to_string() }
}

/// An MPD that is well-formed XML but not a valid one of ours.
fn invalid(message: String) -> LodError {
    LodError::Mpd(message)
}

/// Rejects characters XML 1.0 cannot carry, even as character references.
fn check_chars(what: &str, text: &str) -> Result<(), LodError> {
    match text.chars().find(|&c| !xml_char(c)) {
        Some(c) => Err(invalid(format!("{what} {text:?} contains U+{:04X}, which XML cannot carry", u32::from(c)))),
        None => Ok(()),
    }
}

/// XML 1.0's `Char` production. (Rust's `char` already excludes the surrogates.)
fn xml_char(c: char) -> bool {
    matches!(c, '\t' | '\n' | '\r' | ' '..='\u{fffd}' | '\u{10000}'..)
}

/// Appends ` name="value"`, escaped.
fn push_attribute(out: &mut String, name: &str, value: &str) {
    out.push(' ');
    out.push_str(name);
    out.push_str("=\"");
    push_escaped(out, value, true);
    out.push('"');
}

/// Appends `text` escaped for an attribute value (in double quotes) or for element content.
///
/// In attributes, tab, line feed and carriage return become character references: written
/// literally, a parser would normalise them to spaces. In content only carriage return needs
/// it (parsers turn a literal CR into LF).
pub(crate) fn push_escaped(out: &mut String, text: &str, attribute: bool) {
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\r' => out.push_str("&#13;"),
            '\t' if attribute => out.push_str("&#9;"),
            '\n' if attribute => out.push_str("&#10;"),
            c if !xml_char(c) => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lod(id: &str, faces: u64, bytes: u64) -> Representation {
        Representation {
            faces,
            vertices: faces / 2 + 2,
            ..Representation::new(id, format!("models/asteroid/{id}.x3d"), bytes)
        }
    }

    fn sample() -> Manifest {
        let mut manifest = Manifest::new("asteroid")
            .title("Asteroid (noisy icosphere)")
            .representation(lod("lod0", 327_680, 9_437_184))
            .representation(lod("lod1", 81_920, 2_359_296))
            .representation(lod("lod2", 20_480, 589_824));
        manifest.rank_by_faces();
        manifest
    }

    /// Parses with dash-mpd's model crate (dash-mpd-core: xot, then serde over quick-xml), an
    /// independent reader, as the oracle.
    macro_rules! dash_parse {
        ($xml:expr) => {{ dash_mpd_core::parse(&$xml).unwrap() }};
    }

    #[test]
    fn round_trips_through_xml() {
        let manifest = sample();
        manifest.validate().unwrap();
        assert_eq!(Manifest::parse(&manifest.to_xml()).unwrap(), manifest);
        let untitled = Manifest::new("knot").representation(lod("only", 4, 40));
        assert_eq!(Manifest::parse(&untitled.to_xml()).unwrap(), untitled);
    }

    #[test]
    fn ranks_most_faces_first_and_ties_together() {
        let mut manifest = Manifest::new("m")
            .representation(lod("c", 10, 1))
            .representation(lod("a", 1000, 1))
            .representation(lod("b", 100, 1))
            .representation(lod("b2", 100, 1));
        manifest.rank_by_faces();
        let ranks: Vec<u32> = manifest.representations().iter().map(|r| r.quality_ranking).collect();
        assert_eq!(ranks, [3, 1, 2, 2]);
    }

    #[test]
    fn dash_mpd_reads_what_we_write() {
        let manifest = sample();
        let mpd = dash_parse!(manifest.to_xml());
        assert_eq!(mpd.xmlns.as_deref(), Some(NAMESPACE));
        assert_eq!(mpd.id.as_deref(), Some("asteroid"));
        assert_eq!(mpd.mpdtype.as_deref(), Some("static"));
        assert_eq!(mpd.profiles.as_deref(), Some(PROFILE));
        assert_eq!(mpd.minBufferTime, Some(std::time::Duration::from_secs(1)));
        assert_eq!(mpd.mediaPresentationDuration, Some(std::time::Duration::from_secs(1)));
        let title = mpd.ProgramInformation[0].Title.as_ref().and_then(|t| t.content.as_deref());
        assert_eq!(title, Some("Asteroid (noisy icosphere)"));
        assert_eq!(mpd.periods.len(), 1);
        let adaptations = &mpd.periods[0].adaptations;
        assert_eq!(adaptations.len(), 1);
        assert_eq!(adaptations[0].mimeType.as_deref(), Some(MIME_TYPE));
        let theirs = &adaptations[0].representations;
        assert_eq!(theirs.len(), manifest.representations().len());
        for (theirs, ours) in theirs.iter().zip(manifest.representations()) {
            assert_eq!(theirs.id.as_deref(), Some(ours.id.as_str()));
            assert_eq!(theirs.bandwidth, Some(ours.bandwidth));
            assert_eq!(theirs.qualityRanking.map(u32::from), Some(ours.quality_ranking));
            assert_eq!(theirs.BaseURL.len(), 1);
            assert_eq!(theirs.BaseURL[0].base, ours.base_url);
            assert_eq!(theirs.supplemental_property.len(), 1);
            let property = &theirs.supplemental_property[0];
            assert_eq!(property.schemeIdUri, LOD_SCHEME);
            let counts = parse_counts(property.value.as_deref().unwrap_or_default()).ok();
            assert_eq!(counts, Some((ours.faces, ours.vertices, ours.bytes)));
        }
    }

    #[test]
    fn escapes_markup_in_ids_and_urls() {
        let nasty = Representation {
            faces: 1,
            vertices: 3,
            ..Representation::new(r#"a&b"<c>'"#, r#"lod.x3d?a=1&b="2"<3>"#, 7)
        };
        let manifest = Manifest::new(r#"model "x" & <y>"#).title("Tom & Jerry's <model> \"q\"").representation(nasty);
        manifest.validate().unwrap();
        let xml = manifest.to_xml();
        assert!(xml.contains(r#"id="model &quot;x&quot; &amp; &lt;y&gt;""#), "{xml}");
        assert!(xml.contains(r#"<Representation id="a&amp;b&quot;&lt;c&gt;'""#), "{xml}");
        assert!(xml.contains("<BaseURL>lod.x3d?a=1&amp;b=&quot;2&quot;&lt;3&gt;</BaseURL>"), "{xml}");
        assert_eq!(Manifest::parse(&xml).unwrap(), manifest);

        let mpd = dash_parse!(xml);
        let r = &mpd.periods[0].adaptations[0].representations[0];
        assert_eq!(r.id.as_deref(), Some(r#"a&b"<c>'"#));
        assert_eq!(r.BaseURL[0].base, r#"lod.x3d?a=1&b="2"<3>"#);
        assert_eq!(mpd.id.as_deref(), Some(r#"model "x" & <y>"#));
    }

    #[test]
    fn white_space_in_the_model_id_and_title_survives() {
        let manifest =
            Manifest::new("tab\tnew\nline\rcr").title("two\nlines\r\nand\ttab").representation(lod("a", 1, 1));
        let xml = manifest.to_xml();
        assert!(xml.contains(r#"id="tab&#9;new&#10;line&#13;cr""#), "{xml}");
        assert_eq!(Manifest::parse(&xml).unwrap(), manifest);
    }

    #[test]
    fn characters_xml_cannot_carry_are_replaced_and_rejected() {
        let manifest = Manifest::new("bell\u{7}").representation(lod("a", 1, 1));
        assert!(manifest.to_xml().contains("id=\"bell\u{fffd}\""));
        assert!(matches!(manifest.validate(), Err(LodError::Mpd(m)) if m.contains("U+0007")));
    }

    #[test]
    fn validate_rejects_what_dash_would() {
        let ok = || Manifest::new("m").representation(lod("a", 1, 1));
        ok().validate().unwrap();
        assert!(Manifest::new("").representation(lod("a", 1, 1)).validate().is_err());
        assert!(Manifest::new("m").validate().is_err(), "no representations");
        assert!(ok().representation(lod("a", 2, 2)).validate().is_err(), "duplicate id");
        assert!(Manifest::new("m").representation(lod("a b", 1, 1)).validate().is_err());
        assert!(Manifest::new("m").representation(lod("", 1, 1)).validate().is_err());
        let spaced_url = Representation::new("a", "my file.x3d", 1);
        assert!(Manifest::new("m").representation(spaced_url).validate().is_err());
        let fast = Representation { bandwidth: u64::from(u32::MAX) + 1, ..lod("a", 1, 1) };
        let fast = Manifest::new("m").representation(fast);
        assert!(fast.validate().is_err());
        assert!(fast.to_xml().contains(r#"bandwidth="4294967295""#), "clamped to the schema's maximum");
    }

    #[test]
    fn parse_reads_prefixed_and_extended_mpds() {
        let xml = r#"<?xml version="1.0"?>
<!-- hand-written -->
<d:MPD xmlns:d="urn:mpeg:dash:schema:mpd:2011" xmlns:x="urn:example" id="m"
       profiles="urn:mpeg:dash:profile:full:2011" minBufferTime="PT1S">
  <x:Extra><d:Representation id="ignored"/></x:Extra>
  <d:ProgramInformation><d:Title>A &amp; B<![CDATA[ <c>]]>&#x21;</d:Title></d:ProgramInformation>
  <d:Period>
    <d:AdaptationSet mimeType="model/x3d+xml">
      <d:Representation id="r" bandwidth=" 80 " qualityRanking="1" x:note="skip me">
        <d:EssentialProperty schemeIdUri="urn:other" value="faces=9"/>
        <d:SupplementalProperty schemeIdUri="urn:tower-delta:lod:2026" value="bytes=10, faces=4 ,vertices=4,future=1"/>
        <d:BaseURL>
          r.x3d
        </d:BaseURL>
        <d:BaseURL>mirror/r.x3d</d:BaseURL>
      </d:Representation>
    </d:AdaptationSet>
  </d:Period>
</d:MPD>"#;
        let manifest = Manifest::parse(xml).unwrap();
        assert_eq!(manifest.model_id(), "m");
        assert_eq!(manifest.title_text(), Some("A & B <c>!"));
        assert_eq!(
            manifest.representations(),
            [Representation {
                id: "r".into(),
                base_url: "r.x3d".into(),
                bandwidth: 80,
                quality_ranking: 1,
                faces: 4,
                vertices: 4,
                bytes: 10
            }]
        );
    }

    #[test]
    fn parse_errors_are_clear() {
        let good = sample().to_xml();
        let manifest_error = |xml: &str, needle: &str| match Manifest::parse(xml) {
            Err(LodError::Mpd(message)) => assert!(message.contains(needle), "{message:?} lacks {needle:?}"),
            other => panic!("expected a Manifest error about {needle:?}, got {other:?}"),
        };
        manifest_error("", "no root element");
        manifest_error("<MPD/>", "must be <MPD> in namespace");
        manifest_error(&good.replace(r#" id="asteroid""#, ""), "no id");
        manifest_error(&good.replace(r#"type="static""#, r#"type="dynamic""#), "static");
        manifest_error(&good.replace(r#" bandwidth="75497472""#, ""), "has no bandwidth");
        manifest_error(&good.replace(r#"bandwidth="75497472""#, r#"bandwidth="-1""#), "not an unsigned integer");
        manifest_error(&good.replace(r#" qualityRanking="1""#, ""), "has no qualityRanking");
        manifest_error(&good.replace("<BaseURL>models/asteroid/lod0.x3d</BaseURL>", ""), "has no BaseURL");
        manifest_error(&good.replace("faces=327680,", ""), "needs faces, vertices and bytes");
        manifest_error(&good.replace("faces=327680,", "faces=1,faces=2,"), "twice");
        manifest_error(&good.replace("faces=327680,", "faces=lots,"), "not an unsigned integer");
        manifest_error(&good.replace(LOD_SCHEME, "urn:other"), "has no SupplementalProperty");
        manifest_error(&good.replace(MIME_TYPE, "video/mp4"), "mimeType");
        manifest_error(&good.replace("lod1\"", "lod0\""), "used twice");
        manifest_error(&good.replace("</Title>", "&nbsp;</Title>"), "unknown entity");
        manifest_error(&format!("{good}<MPD/>"), "follows the end");
        manifest_error(&good.replace(NAMESPACE, "urn:example"), "must be <MPD> in namespace");

        let xml_error = |xml: &str| match Manifest::parse(xml) {
            Err(LodError::Xml { message, .. }) => assert!(!message.is_empty()),
            other => panic!("expected an XML error, got {other:?}"),
        };
        xml_error(&good[..good.len() / 2]);
        xml_error(&good.replace("</Period>", "</Perod>"));
        xml_error(&good.replace(r#"type="static""#, r#"type="static" type="static""#));
        xml_error(&good.replace(r#"mimeType="model/x3d+xml""#, r#"mimeType="a&b""#));
        xml_error("<MPD xmlns='urn:mpeg:dash:schema:mpd:2011' id='m'>");
    }

    #[test]
    fn position_of_an_xml_error_points_into_the_input() {
        let good = sample().to_xml();
        let broken = good.replace("</Period>", "</Perod>");
        match Manifest::parse(&broken) {
            Err(LodError::Xml { position, .. }) => {
                assert!(position as usize <= broken.len());
                assert!(position > 0);
            }
            other => panic!("expected an XML error, got {other:?}"),
        }
    }
}
