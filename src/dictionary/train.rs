//! A dictionary trained across many resources, for SDCH or RFC 9842 alike.

use super::DictionaryError;

/// Bytes per training sample: zstd's trainer looks for segments that recur across samples, so
/// large files are cut into pieces of this size.
const SAMPLE_BYTES: usize = 16 * 1024;

/// Trains a dictionary of at most `max_bytes` from `resources` with zstd's trainer (ZDICT,
/// fastCover), which keeps the segments that recur most across them.
///
/// The result is in zstd's dictionary format (a small header and entropy tables, then the
/// content); SDCH and RFC 9842 use it as raw bytes, where only the content part matches
/// anything. Train on public content only: a dictionary reveals what it was built from
/// (RFC 9842 §9.2).
///
/// ```
/// use tower_delta::dictionary::train_dictionary;
///
/// let pages: Vec<Vec<u8>> = (0..200)
///     .map(|i| format!("<X3D><Scene><Shape DEF='part{i}'><IndexedFaceSet coordIndex='{i} 1 2 -1'/></Shape></Scene></X3D>").into_bytes())
///     .collect();
/// let dict = train_dictionary(pages.iter().map(Vec::as_slice), 4096)?;
/// assert!(dict.len() <= 4096);
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
pub fn train_dictionary<'a>(
    resources: impl IntoIterator<Item = &'a [u8]>,
    max_bytes: usize,
) -> Result<Vec<u8>, DictionaryError> {
    let samples: Vec<&[u8]> = resources.into_iter().flat_map(|r| r.chunks(SAMPLE_BYTES)).collect();
    if samples.is_empty() {
        return Err(DictionaryError::Training("no samples".to_owned()));
    }
    zstd::dict::from_samples(&samples, max_bytes).map_err(|e| DictionaryError::Training(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_to_train_on_is_an_error() {
        assert!(matches!(train_dictionary(std::iter::empty(), 1024), Err(DictionaryError::Training(_))));
    }
}
