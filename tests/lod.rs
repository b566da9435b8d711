//! The LOD pipeline on the real meshes of `../shared/models`: X3D round trips, OBJ/PLY import,
//! alignment that keeps every LOD's geometry, bad input.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tower_delta::lod::LodError;
use tower_delta::lod::Mesh;
use tower_delta::lod::align::align;
use tower_delta::lod::import::{MeshFormat, read_mesh_bytes, read_mesh_file};
use tower_delta::lod::model::{LoadOptions, Model};
use tower_delta::lod::x3d::{Document, Limits};
use tower_delta::vcdiff::Encoder;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models")
}

fn x3d_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for model in ["bunny", "suzanne"] {
        for dir in [models().join(model), models().join(model).join("dlod")] {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.extension().is_some_and(|e| e == "x3d") {
                    files.push(path);
                }
            }
        }
    }
    files.sort();
    assert!(files.len() >= 13, "the shared corpus is missing: {files:?}");
    files
}

/// The polygons by position, rotated to start at their smallest corner, sorted: what is drawn.
fn drawn(mesh: &Mesh) -> Vec<Vec<[u64; 3]>> {
    let mut out: Vec<Vec<[u64; 3]>> = mesh
        .faces()
        .map(|f| {
            let mut p: Vec<[u64; 3]> = f
                .iter()
                .map(|&v| {
                    let q = mesh.positions()[v as usize];
                    [q[0].to_bits(), q[1].to_bits(), q[2].to_bits()]
                })
                .collect();
            let at = (0..p.len()).min_by_key(|&i| p[i]).unwrap();
            p.rotate_left(at);
            p
        })
        .collect();
    out.sort();
    out
}

#[test]
fn every_shared_x3d_file_round_trips_byte_for_byte() {
    for path in x3d_files() {
        let text = std::fs::read_to_string(&path).unwrap();
        let doc = Document::parse(&text, &Limits::default()).unwrap();
        assert_eq!(doc.geometry_count(), 1, "{path:?}");
        let meshes = doc.meshes().unwrap();
        assert_eq!(doc.write(&meshes).unwrap(), text, "{path:?}");
    }
}

#[test]
fn obj_and_x3d_of_one_lod_draw_the_same_triangles() {
    let dir = models().join("suzanne/dlod");
    for lod in ["lod030", "lod100"] {
        let x3d = read_mesh_file(&dir.join(format!("{lod}.x3d")), &Limits::default()).unwrap();
        let obj = read_mesh_file(&dir.join(format!("{lod}.obj")), &Limits::default()).unwrap();
        assert_eq!(x3d.mesh.face_count(), obj.mesh.face_count());
        // X3D may print -0.000000 where OBJ prints 0.000000; compare with zeros unsigned.
        let unsign = |m: &Mesh| {
            let positions = m.positions().iter().map(|p| p.map(|c| if c == 0.0 { 0.0 } else { c })).collect();
            Mesh::from_triangles(positions, m.triangles().flatten().collect())
        };
        assert_eq!(drawn(&unsign(&x3d.mesh)), drawn(&unsign(&obj.mesh)), "{lod}");
    }
}

#[test]
fn ply_ascii_and_binary_import() {
    let ascii = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0.1 1 0\n4 0 1 2 3\n";
    let file = read_mesh_bytes(ascii, MeshFormat::Ply, &Limits::default()).unwrap();
    assert_eq!(file.mesh.face(0), &[0, 1, 2, 3]);
    // The float 0.1 comes back as the decimal the author wrote, not its binary expansion.
    assert_eq!(file.mesh.positions()[3][0], 0.1);

    let mut binary = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n\
property double z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n"
        .to_vec();
    for c in [0.0f64, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        binary.extend_from_slice(&c.to_le_bytes());
    }
    binary.push(3);
    for i in [0u32, 1, 2] {
        binary.extend_from_slice(&i.to_le_bytes());
    }
    let file = read_mesh_bytes(&binary, MeshFormat::Ply, &Limits::default()).unwrap();
    assert_eq!(file.mesh.triangle_count(), 1);

    let bad = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 7\n";
    assert!(matches!(read_mesh_bytes(bad, MeshFormat::Ply, &Limits::default()), Err(LodError::IndexOutOfRange { .. })));
}

/// A PLY header is a promise about the payload: one that claims more than the file can hold,
/// or entries with nothing in them (which ply-rs would read forever without consuming a byte),
/// is refused before any payload is read. Other elements are read past, as before.
#[test]
fn ply_headers_that_claim_more_than_the_file_holds_are_refused_before_reading() {
    let triangle = |extra_header: &str| {
        let mut f = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement face 1\nproperty list uchar uint vertex_indices\n{extra_header}end_header\n"
        )
        .into_bytes();
        for c in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            f.extend_from_slice(&c.to_le_bytes());
        }
        f.push(3);
        for i in [0u32, 1, 2] {
            f.extend_from_slice(&i.to_le_bytes());
        }
        f
    };
    let limits = Limits::default();
    let endless = triangle("element junk 18446744073709551615\n");
    let e = read_mesh_bytes(&endless, MeshFormat::Ply, &limits).unwrap_err().to_string();
    assert!(e.contains("no properties"), "{e}");
    let large = triangle("element edge 4000000000\nproperty int vertex1\n");
    let e = read_mesh_bytes(&large, MeshFormat::Ply, &limits).unwrap_err().to_string();
    assert!(e.contains("more than the file"), "{e}");
    let tight = Limits { max_vertices: 2, ..Limits::default() };
    assert!(matches!(
        read_mesh_bytes(&triangle(""), MeshFormat::Ply, &tight),
        Err(LodError::TooMany { what: "vertices", .. })
    ));
    // An element we do not use, declared after the faces and present, is read past.
    let mut with_edges = triangle("element edge 1\nproperty int vertex1\nproperty int vertex2\n");
    for i in [0i32, 1] {
        with_edges.extend_from_slice(&i.to_le_bytes());
    }
    let file = read_mesh_bytes(&with_edges, MeshFormat::Ply, &limits).unwrap();
    assert_eq!(file.mesh.face(0), &[0, 1, 2]);
}

/// One polygon of many corners, fanned into triangles, gives a vertex on every face: building
/// a progressive mesh of it took minutes of a core (the authoring upload holds the build
/// lock meanwhile). It is refused within a work budget; a polygon of a few hundred corners,
/// and the bunny, still build.
#[test]
fn a_progressive_mesh_of_one_huge_polygon_is_refused_instead_of_taking_minutes() {
    let polygon = |corners: usize| {
        let mut mesh = tower_delta::lod::Mesh::new();
        for i in 0..corners {
            let a = i as f64 * std::f64::consts::TAU / corners as f64;
            mesh.push_vertex([a.cos(), a.sin(), 0.0]);
        }
        mesh.push_face(&(0..corners as u32).collect::<Vec<_>>());
        mesh
    };
    assert!(matches!(
        tower_delta::lod::ProgressiveMesh::build(&polygon(20_000)),
        Err(LodError::TooIrregular { triangles: 19_998 })
    ));
    assert!(tower_delta::lod::ProgressiveMesh::build(&polygon(300)).is_ok());
}

/// Colours, normals and texture coordinates follow a geometry's vertices: a LOD that
/// renumbers or drops vertices would leave them on the wrong ones, so a document carrying them
/// (or their index lists) is written back only unchanged. A Coordinate that a line set also
/// uses is shared, as one two face sets use is.
#[test]
fn per_vertex_data_and_coordinates_shared_with_other_nodes_are_not_scrambled() {
    let square = r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex="0 1 2 -1 0 2 3 -1"EXTRA><Coordinate DEF="c" point="0 0 0 1 0 0 1 1 0 0 1 0"/>CHILD</IndexedFaceSet></Shape>LINES</Scene></X3D>"#;
    let doc = |extra: &str, child: &str, lines: &str| {
        Document::parse(
            &square.replace("EXTRA", extra).replace("CHILD", child).replace("LINES", lines),
            &Limits::default(),
        )
        .unwrap()
    };
    let triangle = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], vec![0, 1, 2]);
    for (extra, child, lines, what) in [
        ("", r#"<Color color="1 0 0 0 1 0 0 0 1 1 1 1"/>"#, "", "Color"),
        ("", r#"<TextureCoordinate point="0 0 1 0 1 1 0 1"/>"#, "", "TextureCoordinate"),
        (r#" colorIndex="0 1 2 -1 0 2 3 -1""#, "", "", "colorIndex"),
    ] {
        let d = doc(extra, child, lines);
        let same = d.meshes().unwrap();
        assert!(d.write_with(&same, d.number_format()).is_ok(), "{what}: unchanged is fine");
        match d.write_with(std::slice::from_ref(&triangle), d.number_format()) {
            Err(LodError::PerVertexData { geometry: 0, what: found }) => assert_eq!(found, what),
            other => panic!("{what}: {other:?}"),
        }
    }
    let d = doc("", "", r#"<Shape><IndexedLineSet coordIndex="0 1"><Coordinate USE="c"/></IndexedLineSet></Shape>"#);
    assert!(matches!(
        d.write_with(std::slice::from_ref(&triangle), d.number_format()),
        Err(LodError::SharedCoordinate(0))
    ));
    // The same with the line set first: its Coordinate DEF is the one the face set USEs.
    let text = r#"<X3D><Scene><Shape><IndexedLineSet coordIndex="0 1"><Coordinate DEF="c" point="0 0 0 1 0 0 1 1 0 0 1 0"/></IndexedLineSet></Shape><Shape><IndexedFaceSet coordIndex="0 1 2 -1 0 2 3 -1"><Coordinate USE="c"/></IndexedFaceSet></Shape></Scene></X3D>"#;
    let d = Document::parse(text, &Limits::default()).unwrap();
    assert_eq!(d.mesh(0).unwrap().positions()[2], [1.0, 1.0, 0.0]);
    assert!(d.write_with(&d.meshes().unwrap(), d.number_format()).is_ok(), "unchanged is fine");
    assert!(matches!(
        d.write_with(std::slice::from_ref(&triangle), d.number_format()),
        Err(LodError::SharedCoordinate(0))
    ));
    // Without any of them the geometry is rewritten as before.
    let d = doc("", "", "");
    assert!(d.write_with(&[triangle], d.number_format()).unwrap().contains(r#"coordIndex="0 1 2 -1""#));
}

/// An empty geometry node beside real ones draws nothing and is written back as it was; it
/// does not make the document unusable.
#[test]
fn an_empty_geometry_beside_real_ones_is_kept() {
    let source = r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex=""><Coordinate point=""/></IndexedFaceSet></Shape><Shape><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape></Scene></X3D>"#;
    let doc = Document::parse(source, &Limits::default()).unwrap();
    let meshes = doc.meshes().unwrap();
    assert_eq!(meshes.len(), 2);
    assert_eq!(meshes[0].face_count(), 0);
    let written = doc.write_with(&meshes, doc.number_format()).unwrap();
    assert!(written.contains(r#"coordIndex="0 1 2 -1""#), "{written}");
    assert!(written.contains(r#"<IndexedFaceSet coordIndex="">"#), "{written}");
}

/// One large `Coordinate` shared by `USE` from thousands of face sets: each face set's mesh
/// holds its own copy of the points, so the copies together (here 10 million vertices, over the
/// default 8 million) are refused while the document is read, before any is made; an upload
/// of a few hundred kilobytes must not make the server allocate gigabytes.
#[test]
fn a_coordinate_shared_by_thousands_of_face_sets_is_refused_before_it_is_copied() {
    let mut text = String::from(r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate DEF="c" point=""#);
    for i in 0..10_000 {
        text.push_str(&format!("{i} 0 0 "));
    }
    text.push_str(r#""/></IndexedFaceSet></Shape>"#);
    for _ in 0..999 {
        text.push_str(r#"<Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate USE="c"/></IndexedFaceSet></Shape>"#);
    }
    text.push_str("</Scene></X3D>");
    let limits = Limits::default();
    assert!(matches!(Document::parse(&text, &limits), Err(LodError::TooMany { what: "vertices", .. })));
    assert!(matches!(
        read_mesh_bytes(text.as_bytes(), MeshFormat::X3d, &limits),
        Err(LodError::TooMany { what: "vertices", .. })
    ));
    // Under the limit, all geometry still comes out as one mesh, indices offset per node.
    let few = text.replacen(
        r#"<Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate USE="c"/></IndexedFaceSet></Shape>"#,
        "",
        997,
    );
    let file = read_mesh_bytes(few.as_bytes(), MeshFormat::X3d, &limits).unwrap();
    assert_eq!(file.mesh.vertex_count(), 30_000);
    assert_eq!(file.mesh.face(2), &[20_000, 20_001, 20_002]);
}

/// tobj computes `vn * 3 + 2` (and `vt * 2 + 1`) from a face's indices unchecked: a crafted
/// index overflowed, a panic here since tests keep overflow checks on. Normals and texture
/// coordinates are not used, so they are not read: such a face is the triangle its vertex
/// indices make, and a vertex index naming no vertex is an OBJ error, however large.
#[test]
fn obj_face_indices_that_would_overflow_do_not_panic() {
    let read = |faces: &str| {
        let text = format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\n{faces}\n");
        read_mesh_bytes(text.as_bytes(), MeshFormat::Obj, &Limits::default())
    };
    for faces in [
        "f 1//7000000000000000000 2//1 3//1",
        "f 1/7000000000000000000 2/1 3/1",
        "f 1/1/-7000000000000000000 2/1/1 3/1/1",
    ] {
        let file = read(faces).unwrap_or_else(|e| panic!("{faces}: {e}"));
        assert_eq!(file.mesh.face(0), &[0, 1, 2], "{faces}");
    }
    assert_eq!(read("f -3 -2 -1").unwrap().mesh.face(0), &[0, 1, 2]);
    for faces in
        ["f 7000000000000000000 2 3", "f -7000000000000000000 1 2", "f 0 1 2", "f 1 2 4", "f -4 1 2", "f 1 2 x"]
    {
        match read(faces) {
            Err(LodError::Obj(_)) => {}
            other => panic!("{faces}: {other:?}"),
        }
    }
}

/// The limits bound what tobj is asked to build: an OBJ over them is refused from a count of
/// its text, not after tobj has built it all (the index limit was not applied to OBJ at all).
#[test]
fn obj_over_the_limits_is_refused_before_it_is_read() {
    let mut polygon = String::new();
    for i in 0..1000 {
        let a = i as f64 * std::f64::consts::TAU / 1000.0;
        polygon.push_str(&format!("v {} {} 0\n", a.cos(), a.sin()));
    }
    polygon.push('f');
    for i in 1..=1000 {
        polygon.push_str(&format!(" {i}"));
    }
    polygon.push('\n');
    let read = |limits: &Limits| read_mesh_bytes(polygon.as_bytes(), MeshFormat::Obj, limits);
    assert_eq!(read(&Limits::default()).unwrap().mesh.face(0).len(), 1000);
    match read(&Limits { max_indices: 10, ..Limits::default() }) {
        Err(LodError::TooMany { what: "indices", limit: 10, .. }) => {}
        other => panic!("{other:?}"),
    }
    match read(&Limits { max_vertices: 999, ..Limits::default() }) {
        Err(LodError::TooMany { what: "vertices", count: 1000, limit: 999 }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_files_give_errors_that_name_the_file() {
    let dir = std::env::temp_dir().join(format!("tower-delta-lod-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases: &[(&str, &[u8], &str)] = &[
        ("notxml.x3d", b"this is not XML <<<", "not well-formed XML"),
        ("nan.obj", b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "NaN"),
        ("range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "OBJ"),
        ("empty.obj", b"# nothing\n", "no geometry"),
        ("mesh.stl", b"solid", "unknown mesh format"),
    ];
    for (name, bytes, message) in cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        let error = read_mesh_file(&path, &Limits::default()).unwrap_err().to_string();
        assert!(error.contains(name) && error.contains(message), "{name}: {error}");
    }
    // A 2 GB file is refused from its size, before a byte is read.
    let huge = dir.join("huge.x3d");
    std::fs::File::create(&huge).unwrap().set_len(2 << 30).unwrap();
    let error = read_mesh_file(&huge, &Limits::default()).unwrap_err();
    assert!(error.to_string().contains("over the limit"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn dlod(model: &str) -> Vec<Mesh> {
    let dir = models().join(model).join("dlod");
    ["lod030", "lod040", "lod060", "lod070", "lod090", "lod100"]
        .iter()
        .map(|l| read_mesh_file(&dir.join(format!("{l}.x3d")), &Limits::default()).unwrap().mesh)
        .collect()
}

#[test]
fn alignment_keeps_every_lod_drawing_the_same_triangles() {
    for model in ["suzanne", "bunny"] {
        let lods = dlod(model);
        let aligned = align(&lods);
        for (k, (a, b)) in lods.iter().zip(&aligned).enumerate() {
            b.validate().unwrap();
            assert_eq!(a.vertex_count(), b.vertex_count(), "{model} {k}");
            assert_eq!(drawn(a), drawn(b), "{model} LOD {k} changed what it draws");
        }
    }
}

#[test]
fn aligned_vertices_shared_with_the_previous_lod_keep_their_index() {
    let aligned = align(&dlod("bunny"));
    for pair in aligned.windows(2) {
        let before: HashMap<[u64; 3], u32> =
            pair[0].positions().iter().enumerate().map(|(i, p)| (p.map(f64::to_bits), i as u32)).collect();
        let mut shared = 0;
        for (i, p) in pair[1].positions().iter().enumerate() {
            if let Some(&j) = before.get(&p.map(f64::to_bits)) {
                shared += 1;
                assert_eq!(i as u32, j);
            }
        }
        assert!(shared > pair[0].vertex_count() / 4, "too few shared vertices: {shared}");
    }
}

#[test]
fn aligned_dlod_deltas_are_smaller_than_as_made() {
    let dir = models().join("bunny/dlod");
    let raw = Model::discrete_dir("bunny", &dir, &LoadOptions { align: false, ..LoadOptions::default() }).unwrap();
    let aligned = Model::discrete_dir("bunny", &dir, &LoadOptions::default()).unwrap();
    let encoder = Encoder::new().level(6);
    let chain = |m: &Model| -> usize {
        m.lods().windows(2).map(|w| encoder.encode(w[0].x3d.as_bytes(), w[1].x3d.as_bytes()).len()).sum()
    };
    let (raw, aligned) = (chain(&raw), chain(&aligned));
    assert!(aligned * 10 < raw * 8, "aligned chain {aligned} bytes vs as made {raw}");
}

#[test]
fn a_dlod_directory_loads_in_face_order_with_rankings_and_toml() {
    let dir = std::env::temp_dir().join(format!("tower-delta-lod-toml-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for lod in ["lod030", "lod100"] {
        std::fs::copy(models().join(format!("suzanne/dlod/{lod}.x3d")), dir.join(format!("{lod}.x3d"))).unwrap();
        // The OBJ twin of a file is the same LOD, not another.
        std::fs::copy(models().join(format!("suzanne/dlod/{lod}.obj")), dir.join(format!("{lod}.obj"))).unwrap();
    }
    let model = Model::discrete_dir("s", &dir, &LoadOptions::default()).unwrap();
    assert_eq!(
        model.lods().iter().map(|l| (l.id.as_str(), l.quality_ranking)).collect::<Vec<_>>(),
        [("lod030", 2), ("lod100", 1)]
    );
    std::fs::write(
        dir.join("lods.toml"),
        "title = \"Suzanne\"\n[[lod]]\nfile = \"lod100.x3d\"\nid = \"high\"\nbandwidth = 1000\n[[lod]]\nfile = \"lod030.obj\"\nid = \"low\"\n",
    )
    .unwrap();
    let model = Model::discrete_dir("s", &dir, &LoadOptions::default()).unwrap();
    assert_eq!(model.title(), "Suzanne");
    assert_eq!(model.lods()[0].id, "low");
    assert_eq!(model.lods()[1].bandwidth, 1000);
    std::fs::write(dir.join("lods.toml"), "[[lod]]\nfile = 3\n").unwrap();
    let error = Model::discrete_dir("s", &dir, &LoadOptions::default()).unwrap_err().to_string();
    assert!(error.contains("lods.toml"), "{error}");
    // An id must be a URL path segment and an MPD id: the error names the LOD's file.
    for id in ["a/b", "v#2", "lod 30", ".x", ""] {
        std::fs::write(dir.join("lods.toml"), format!("[[lod]]\nfile = \"lod100.x3d\"\nid = {id:?}\n")).unwrap();
        let error = Model::discrete_dir("s", &dir, &LoadOptions::default()).unwrap_err().to_string();
        assert!(error.contains("lod100.x3d") && error.contains("LOD id"), "{id:?}: {error}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn clod_from_a_mesh_file_has_prefix_points_across_listed_lods() {
    let path = models().join("suzanne/subdiv1.obj");
    let model = Model::load("s", &path, &LoadOptions::default()).unwrap();
    let lods = model.lods();
    assert_eq!(lods.len(), 6);
    for pair in lods.windows(2) {
        let (a, b) = (&pair[0].meshes[0], &pair[1].meshes[0]);
        assert!(a.face_count() < b.face_count());
        assert_eq!(a.positions(), &b.positions()[..a.vertex_count()]);
    }
    let cut = model.at_ratio(0.37).unwrap();
    let faces = cut.faces as f64 / model.full_faces() as f64;
    assert!((faces - 0.37).abs() < 0.02, "{faces}");
    let doc = Document::parse(&cut.x3d, &Limits::default()).unwrap();
    assert_eq!(doc.mesh(0).unwrap(), cut.meshes[0]);
}

#[test]
fn cuts_on_request_are_kept_by_recent_use_within_a_byte_budget_and_same_counts_share_one() {
    let path = models().join("suzanne/subdiv1.obj");
    let one = Model::load("s", &path, &LoadOptions::default()).unwrap().at_ratio(0.37).unwrap();
    // Room for about two cuts of this size.
    let budget = (one.x3d.len() + one.vertices * 24 + one.faces * 16) * 5 / 2;
    let options = LoadOptions { max_cached_cut_bytes: budget, ..LoadOptions::default() };
    let model = Model::load("s", &path, &options).unwrap();
    let a = model.at_ratio(0.37).unwrap();
    let b = model.at_ratio(0.38).unwrap();
    assert!(model.cached_at_ratio(0.37).is_some(), "used again: now the most recent");
    let _c = model.at_ratio(0.36).unwrap();
    assert!(model.cached_at_ratio(0.37).is_some_and(|l| Arc::ptr_eq(&l, &a)), "the most recently used stays");
    assert!(model.cached_at_ratio(0.38).is_none(), "the least recently used went, for the budget");
    assert!(model.cached_at_ratio(0.38 + 1e-12).is_none());
    drop(b);
    // A ratio that asks the (one) node for the same face count is the same cut.
    let full = model.full_faces() as f64;
    let asked = (0.37 * full + 1e-6).floor();
    assert!(model.cached_at_ratio((asked + 0.25) / full).is_some_and(|l| Arc::ptr_eq(&l, &a)));
}

#[test]
fn cuts_that_resolve_to_the_same_vertices_are_one_and_listed_lods_are_found_by_them() {
    // A collapse removes one or two faces: neighbouring face targets often cut the same
    // vertices, hence the same bytes, which must be one cut (not a second copy, hashed again).
    let path = models().join("suzanne/subdiv1.obj");
    let model = Model::load("s", &path, &LoadOptions::default()).unwrap();
    let full = model.full_faces() as f64;
    let cuts: Vec<_> = (1000..1040).map(|t| model.at_ratio((f64::from(t) + 0.5) / full).unwrap()).collect();
    let mut shared = 0;
    for pair in cuts.windows(2) {
        if pair[0].vertices == pair[1].vertices {
            assert!(Arc::ptr_eq(&pair[0], &pair[1]), "{} vertices cut twice", pair[0].vertices);
            shared += 1;
        }
    }
    assert!(shared > 0, "no two targets cut the same vertices: the check above checked nothing");
    let mut found = 0;
    for listed in model.lods() {
        let above = model.at_ratio((listed.faces as f64 + 1.5) / full).unwrap();
        if above.vertices == listed.vertices {
            assert!(Arc::ptr_eq(&above, listed), "{}: a copy of a listed LOD", listed.id);
            found += 1;
        }
    }
    assert!(found > 0);
}

#[test]
fn a_continuous_model_keeps_an_empty_node_lists_a_lod_once_and_bounds_its_listed_bytes() {
    let source = r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex=""><Coordinate point=""/></IndexedFaceSet></Shape><Shape><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape></Scene></X3D>"#;
    let doc = Document::parse(source, &Limits::default()).unwrap();
    let meshes = doc.meshes().unwrap();
    let model =
        Model::continuous("t", "t", meshes, Some(doc), &LoadOptions::default()).expect("the empty node is kept");
    // One triangle does not simplify: the six default ratios all cut it whole.
    assert_eq!(model.lods().len(), 1, "{:?}", model.lods().iter().map(|l| &l.id).collect::<Vec<_>>());
    let cut = model.at_ratio(0.5).unwrap();
    assert!(cut.x3d.contains(r#"<IndexedFaceSet coordIndex="">"#), "{}", cut.x3d);
    assert!(cut.x3d.contains(r#"coordIndex="0 1 2 -1""#), "{}", cut.x3d);

    let path = models().join("suzanne/subdiv1.obj");
    let tight = LoadOptions { max_listed_bytes: 100_000, ..LoadOptions::default() };
    match Model::load("s", &path, &tight) {
        Err(e) => assert!(e.to_string().contains("listed LODs"), "{e}"),
        Ok(m) => panic!("{} listed LODs within 100 kB", m.lods().len()),
    }
}

#[test]
fn aligning_a_mesh_with_an_index_out_of_range_returns_it_unchanged() {
    let mut good = Mesh::new();
    for p in [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        good.push_vertex(p);
    }
    good.push_face(&[0, 1, 2]);
    // Not a prefix of the first (which would be returned as it is before any lookup).
    let mut bad = Mesh::new();
    for p in [[5.0, 5.0, 5.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        bad.push_vertex(p);
    }
    bad.push_face(&[0, 1, 2]);
    bad.push_face(&[0, 1, 9]);
    let out = align(&[good.clone(), bad.clone()]);
    assert_eq!(out, vec![good, bad]);
}
