//! The X3D instance the layer benchmarks serve: about 105 kB of `coordIndex`, whose versions
//! differ in one index of every fifty faces.

use bytes::Bytes;

/// Version `version` of the instance.
pub fn instance(version: u32) -> Bytes {
    let mut s = String::from("<X3D><Scene><Shape><IndexedFaceSet coordIndex=\"");
    for i in 0..6000 {
        s.push_str(&format!("{} {} {} -1 ", i, i + 1, (i * 7 + version * (i % 50 == 0) as u32) % 6000));
    }
    s.push_str("\"/></Shape></Scene></X3D>");
    Bytes::from(s)
}
