//! Decoders nobody here wrote, for RFC 9842 bodies: the zstd CLI and python-zstandard for
//! `dcz`, Google's brotli C library (through `ctypes`) for `dcb`. `.ci/run` installs them.

use super::Scratch;
use std::path::Path;
use std::process::Command;

pub fn zstd_cli() -> &'static str {
    let ok = Command::new("zstd").arg("-V").output().is_ok_and(|o| o.status.success());
    assert!(ok, "the zstd CLI is required for the dcz interop tests: apt-get install -y zstd (.ci/run does)");
    "zstd"
}

/// Runs the zstd CLI; returns stdout on success, stderr on failure.
pub fn zstd(args: &[&str], files: &[&Path]) -> Result<Vec<u8>, String> {
    let out = Command::new(zstd_cli()).args(["-q", "-c"]).args(args).args(files).output().unwrap();
    if out.status.success() { Ok(out.stdout) } else { Err(String::from_utf8_lossy(&out.stderr).into_owned()) }
}

/// Decodes a zstd payload with the CLI: `-D` (auto loading) unless `prefix`, else
/// `--patch-from` (raw prefix). `-M8`: 8 MiB, RFC 9842's smallest window a client must accept,
/// the limit for every dictionary used here.
pub fn zstd_decode(dir: &Scratch, dictionary: &[u8], payload: &[u8], prefix: bool) -> Result<Vec<u8>, String> {
    let dict = dir.file("dictionary", dictionary);
    let input = dir.file("payload.zst", payload);
    let reference = if prefix { format!("--patch-from={}", dict.display()) } else { String::new() };
    let mut args = vec!["-d", "-M8MB"];
    if prefix {
        args.push(&reference);
    } else {
        args.extend(["-D", dict.to_str().unwrap()]);
    }
    zstd(&args, &[&input])
}

/// python-zstandard: `DICT IN OUT` decodes every frame of IN with DICT loaded as raw content,
/// refusing windows over 8 MiB.
pub const PYTHON_ZSTANDARD: &str = r#"
import io, sys, zstandard
dict_path, in_path, out_path = sys.argv[1:4]
raw = zstandard.ZstdCompressionDict(open(dict_path, "rb").read(), dict_type=zstandard.DICT_TYPE_RAWCONTENT)
dctx = zstandard.ZstdDecompressor(dict_data=raw, max_window_size=8 << 20)
out = dctx.stream_reader(io.BytesIO(open(in_path, "rb").read()), read_across_frames=True).read()
open(out_path, "wb").write(out)
"#;

pub fn python_zstandard_decode(dir: &Scratch, dictionary: &[u8], payload: &[u8]) -> Result<Vec<u8>, String> {
    let dict = dir.file("py-dictionary", dictionary);
    let input = dir.file("py-payload.zst", payload);
    let out = dir.0.join("py-out");
    let run = Command::new("python3").arg("-c").arg(PYTHON_ZSTANDARD).arg(&dict).arg(&input).arg(&out).output();
    let run = run.unwrap_or_else(|e| panic!("python3 is required for the dcz interop tests: {e}"));
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(
        !stderr.contains("ModuleNotFoundError"),
        "python-zstandard is required: python3 -m pip install zstandard==0.25.0 (.ci/run does). {stderr}"
    );
    if run.status.success() { Ok(std::fs::read(&out).unwrap()) } else { Err(stderr) }
}

/// Google's brotli through `ctypes`: `decode DICT IN OUT` or `encode DICT IN OUT QUALITY LGWIN`.
/// Prints the library version on stderr; exits non-zero with the decoder's error otherwise.
pub const GOOGLE_BROTLI: &str = r#"
import ctypes, sys, _brotli
from ctypes import POINTER, byref, c_int, c_size_t, c_uint8, c_uint32, c_void_p
lib = ctypes.CDLL(_brotli.__file__)
RAW = 0  # BROTLI_SHARED_DICTIONARY_RAW
lib.BrotliDecoderVersion.restype = c_uint32
lib.BrotliDecoderCreateInstance.restype = c_void_p
lib.BrotliDecoderCreateInstance.argtypes = [c_void_p, c_void_p, c_void_p]
lib.BrotliDecoderAttachDictionary.argtypes = [c_void_p, c_int, c_size_t, POINTER(c_uint8)]
lib.BrotliDecoderDecompressStream.argtypes = [c_void_p, POINTER(c_size_t), POINTER(POINTER(c_uint8)),
                                              POINTER(c_size_t), POINTER(POINTER(c_uint8)), c_void_p]
lib.BrotliDecoderGetErrorCode.argtypes = [c_void_p]
lib.BrotliDecoderErrorString.restype = ctypes.c_char_p
lib.BrotliDecoderDestroyInstance.argtypes = [c_void_p]
lib.BrotliEncoderCreateInstance.restype = c_void_p
lib.BrotliEncoderCreateInstance.argtypes = [c_void_p, c_void_p, c_void_p]
lib.BrotliEncoderSetParameter.argtypes = [c_void_p, c_int, c_uint32]
lib.BrotliEncoderPrepareDictionary.restype = c_void_p
lib.BrotliEncoderPrepareDictionary.argtypes = [c_int, c_size_t, POINTER(c_uint8), c_int, c_void_p, c_void_p, c_void_p]
lib.BrotliEncoderAttachPreparedDictionary.argtypes = [c_void_p, c_void_p]
lib.BrotliEncoderCompressStream.argtypes = [c_void_p, c_int, POINTER(c_size_t), POINTER(POINTER(c_uint8)),
                                            POINTER(c_size_t), POINTER(POINTER(c_uint8)), c_void_p]
lib.BrotliEncoderIsFinished.argtypes = [c_void_p]
lib.BrotliEncoderDestroyInstance.argtypes = [c_void_p]
lib.BrotliEncoderDestroyPreparedDictionary.argtypes = [c_void_p]

def buf(data):
    b = (c_uint8 * max(len(data), 1)).from_buffer_copy(data or b"\0")
    return b, ctypes.cast(b, POINTER(c_uint8))

mode, dict_path, in_path, out_path = sys.argv[1:5]
dictionary, data = open(dict_path, "rb").read(), open(in_path, "rb").read()
dict_buf, dict_ptr = buf(dictionary)
in_buf, next_in = buf(data)
avail_in = c_size_t(len(data))
CHUNK = 1 << 16
out_buf = (c_uint8 * CHUNK)()
out = bytearray()
v = lib.BrotliDecoderVersion()
sys.stderr.write("google brotli %d.%d.%d\n" % (v >> 24, (v >> 12) & 0xfff, v & 0xfff))
if mode == "decode":
    s = lib.BrotliDecoderCreateInstance(None, None, None)
    if dictionary and not lib.BrotliDecoderAttachDictionary(s, RAW, len(dictionary), dict_ptr):
        sys.exit("attach failed")
    while True:
        avail_out, next_out = c_size_t(CHUNK), ctypes.cast(out_buf, POINTER(c_uint8))
        r = lib.BrotliDecoderDecompressStream(s, byref(avail_in), byref(next_in), byref(avail_out), byref(next_out), None)
        out += ctypes.string_at(out_buf, CHUNK - avail_out.value)
        if r == 1:  # SUCCESS
            if avail_in.value:
                sys.exit("trailing bytes")
            break
        if r == 2:  # NEEDS_MORE_INPUT
            sys.exit("truncated")
        if r != 3:  # not NEEDS_MORE_OUTPUT: an error
            sys.exit(lib.BrotliDecoderErrorString(lib.BrotliDecoderGetErrorCode(s)).decode())
    lib.BrotliDecoderDestroyInstance(s)
else:
    quality, lgwin = int(sys.argv[5]), int(sys.argv[6])
    s = lib.BrotliEncoderCreateInstance(None, None, None)
    lib.BrotliEncoderSetParameter(s, 1, quality)  # BROTLI_PARAM_QUALITY
    lib.BrotliEncoderSetParameter(s, 2, lgwin)  # BROTLI_PARAM_LGWIN
    prepared = None
    if dictionary:
        prepared = lib.BrotliEncoderPrepareDictionary(RAW, len(dictionary), dict_ptr, quality, None, None, None)
        if not prepared or not lib.BrotliEncoderAttachPreparedDictionary(s, prepared):
            sys.exit("prepare/attach failed")
    while not lib.BrotliEncoderIsFinished(s):
        avail_out, next_out = c_size_t(CHUNK), ctypes.cast(out_buf, POINTER(c_uint8))
        if not lib.BrotliEncoderCompressStream(s, 2, byref(avail_in), byref(next_in), byref(avail_out), byref(next_out), None):
            sys.exit("encoder failed")  # 2: BROTLI_OPERATION_FINISH
        out += ctypes.string_at(out_buf, CHUNK - avail_out.value)
    lib.BrotliEncoderDestroyInstance(s)
    if prepared:
        lib.BrotliEncoderDestroyPreparedDictionary(prepared)
open(out_path, "wb").write(out)
"#;

pub fn google_brotli(dir: &Scratch, args: &[&str], dictionary: &[u8], input: &[u8]) -> Result<Vec<u8>, String> {
    let dict = dir.file("brotli-dictionary", dictionary);
    let input = dir.file("brotli-input", input);
    let out = dir.0.join("brotli-output");
    let _ = std::fs::remove_file(&out);
    let run = Command::new("python3")
        .arg("-c")
        .arg(GOOGLE_BROTLI)
        .arg(args[0])
        .arg(&dict)
        .arg(&input)
        .arg(&out)
        .args(&args[1..])
        .output();
    let run = run.unwrap_or_else(|e| panic!("python3 is required for the dcb interop tests: {e}"));
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(
        !stderr.contains("ModuleNotFoundError")
            && !stderr.contains("undefined symbol")
            && !stderr.contains("AttributeError"),
        "Google's brotli 1.1+ is required for the dcb interop tests: python3 -m pip install brotli==1.2.1 \
         (.ci/run does). {stderr}"
    );
    if run.status.success() { Ok(std::fs::read(&out).unwrap()) } else { Err(stderr) }
}

/// Decodes a whole `dcz` body with the zstd CLI (which skips the header: it is a skippable
/// frame), with the dictionary loaded as a raw prefix.
pub fn zstd_cli_decode_dcz(dir: &Scratch, dictionary: &[u8], body: &[u8]) -> Result<Vec<u8>, String> {
    zstd_decode(dir, dictionary, body, true)
}

/// Decodes a whole `dcb` body with Google's brotli: checks the 36-byte header's magic, then
/// decodes what follows with the dictionary attached as a raw shared dictionary.
pub fn google_brotli_decode_dcb(dir: &Scratch, dictionary: &[u8], body: &[u8]) -> Result<Vec<u8>, String> {
    if body.len() < 36 || body[..4] != [0xFF, 0x44, 0x43, 0x42] {
        return Err("not a dcb body".into());
    }
    google_brotli(dir, &["decode"], dictionary, &body[36..])
}

/// Decodes a plain `br` body (no dictionary) with Google's brotli.
pub fn google_brotli_decode(dir: &Scratch, body: &[u8]) -> Result<Vec<u8>, String> {
    google_brotli(dir, &["decode"], &[], body)
}

/// Decodes a plain `zstd` body with the zstd CLI, refusing windows over 8 MiB (RFC 9659).
pub fn zstd_cli_decode(dir: &Scratch, body: &[u8]) -> Result<Vec<u8>, String> {
    let input = dir.file("plain.zst", body);
    zstd(&["-d", "-M8MB"], &[&input])
}

/// Decodes a `gzip` body with the gzip CLI.
pub fn gzip_cli_decode(dir: &Scratch, body: &[u8]) -> Result<Vec<u8>, String> {
    let input = dir.file("plain.gz", body);
    let out = Command::new("gzip").arg("-dc").arg(&input).output().expect("gzip is installed");
    if out.status.success() { Ok(out.stdout) } else { Err(String::from_utf8_lossy(&out.stderr).into_owned()) }
}
