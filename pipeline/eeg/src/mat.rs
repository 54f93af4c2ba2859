//! MATLAB Level 5 MAT files (what `save -v7` and `scipy.io.savemat` write), enough of them to
//! read and write EEGLAB `.set` files: numeric arrays of any class (read as `f64`), char
//! arrays, cell arrays, structs and struct arrays, zlib-compressed elements (`miCOMPRESSED`),
//! both byte orders. Classes EEGLAB never needs (sparse, function handles, MCOS objects) are
//! kept as [`MatValue::Unsupported`] so one odd field does not make a whole file unreadable.
//!
//! MAT v7.3 files are HDF5 containers; they are recognised and refused with an error that
//! says so, rather than being misparsed.
//!
//! Layout reference: MathWorks, "MAT-File Format" (matfile_format.pdf), chapter 1.

use crate::EegError;
use std::io::{Read, Write};
use std::path::Path;

const FORMAT: &str = "MAT v5";

// Data types (tag `type` field).
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

// Array classes (array flags, low byte).
const MX_CELL: u8 = 1;
const MX_STRUCT: u8 = 2;
const MX_OBJECT: u8 = 3;
const MX_CHAR: u8 = 4;
const MX_DOUBLE: u8 = 6;

/// Deepest nesting of cells/structs we follow; real files use fewer than ten levels, and the
/// limit keeps hostile input from exhausting the stack.
const MAX_DEPTH: usize = 64;
/// Largest decompressed element we accept (a 4 GiB `.set` is not an EEG recording).
const MAX_INFLATED: u64 = 1 << 32;

/// One MATLAB value. Dimensions are MATLAB's (column-major, at least two).
#[derive(Debug, Clone, PartialEq)]
pub enum MatValue {
    /// Any numeric or logical class, converted to `f64`, column-major. Imaginary parts dropped.
    Numeric { dims: Vec<usize>, data: Vec<f64> },
    /// A char array, column-major characters.
    Char { dims: Vec<usize>, chars: Vec<char> },
    /// A cell array, column-major.
    Cell { dims: Vec<usize>, items: Vec<MatValue> },
    /// A struct array: `elems[i][f]` is field `fields[f]` of element `i` (column-major).
    Struct { dims: Vec<usize>, fields: Vec<String>, elems: Vec<Vec<MatValue>> },
    /// A class this reader skips (sparse, function handle, opaque object); holds the class id.
    Unsupported { class: u8 },
}

impl MatValue {
    /// A 1 x n char row (what MATLAB writes for `'text'`); empty strings are 0 x 0.
    pub fn string(s: &str) -> MatValue {
        let chars: Vec<char> = s.chars().collect();
        let dims = if chars.is_empty() { vec![0, 0] } else { vec![1, chars.len()] };
        MatValue::Char { dims, chars }
    }
    /// A 1 x 1 double.
    pub fn scalar(x: f64) -> MatValue {
        MatValue::Numeric { dims: vec![1, 1], data: vec![x] }
    }
    /// The empty double `[]`.
    pub fn empty() -> MatValue {
        MatValue::Numeric { dims: vec![0, 0], data: vec![] }
    }
    /// A 1 x 1 struct from (field, value) pairs.
    pub fn struct1(fields: Vec<(&str, MatValue)>) -> MatValue {
        let (names, values): (Vec<String>, Vec<MatValue>) = fields.into_iter().map(|(n, v)| (n.to_string(), v)).unzip();
        MatValue::Struct { dims: vec![1, 1], fields: names, elems: vec![values] }
    }

    /// Text of a char array; a multi-row char matrix gives its first row.
    pub fn as_string(&self) -> Option<String> {
        match self {
            MatValue::Char { dims, chars } => {
                let rows = dims.first().copied().unwrap_or(0);
                if rows <= 1 { Some(chars.iter().collect()) } else { Some(chars.iter().step_by(rows).collect()) }
            }
            _ => None,
        }
    }
    /// First element of a numeric array.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            MatValue::Numeric { data, .. } => data.first().copied(),
            _ => None,
        }
    }
    /// Field `name` of struct element `i`.
    pub fn field(&self, i: usize, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct { fields, elems, .. } => {
                let f = fields.iter().position(|n| n == name)?;
                elems.get(i)?.get(f)
            }
            _ => None,
        }
    }
    /// Number of elements (struct elements, cells, numbers or chars).
    pub fn len(&self) -> usize {
        match self {
            MatValue::Numeric { data, .. } => data.len(),
            MatValue::Char { chars, .. } => chars.len(),
            MatValue::Cell { items, .. } => items.len(),
            MatValue::Struct { elems, .. } => elems.len(),
            MatValue::Unsupported { .. } => 0,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Reads all variables of a MAT v5 file.
pub fn read_mat_file(path: &Path) -> Result<Vec<(String, MatValue)>, EegError> {
    let bytes = std::fs::read(path).map_err(|e| EegError::io(path, e))?;
    parse_mat(&bytes, path)
}

/// Parses MAT v5 bytes; `path` is only used to name the file in errors.
pub fn parse_mat(bytes: &[u8], path: &Path) -> Result<Vec<(String, MatValue)>, EegError> {
    if bytes.len() >= 8 && &bytes[..8] == b"\x89HDF\r\n\x1a\n" || is_v73(bytes) {
        return Err(EegError::unsupported(
            path,
            "MAT file",
            "this is a MAT v7.3 (HDF5) file; save it from MATLAB/EEGLAB with `save -v7` \
             (pop_saveset(..., 'version', '7')) or convert it, then read it again",
        ));
    }
    let header = bytes.get(..128).ok_or_else(|| {
        EegError::format(path, FORMAT, format!("file is {} bytes, shorter than the 128-byte header", bytes.len()))
    })?;
    let big_endian = match &header[126..128] {
        b"IM" => false,
        b"MI" => true,
        other => {
            return Err(EegError::format(
                path,
                FORMAT,
                format!("bad endian indicator {other:?} at byte 126 (expected \"IM\" or \"MI\"); not a MAT v5 file"),
            ));
        }
    };
    let mut vars = Vec::new();
    let mut r = Reader { buf: bytes, pos: 128, be: big_endian };
    while r.pos + 8 <= bytes.len() {
        let at = r.pos;
        let (ty, data) = r.top_level_element().map_err(|m| fmt_err(path, at, m))?;
        parse_top_level(ty, data, big_endian, &mut vars).map_err(|m| fmt_err(path, at, m))?;
    }
    Ok(vars)
}

fn fmt_err(path: &Path, at: usize, m: String) -> EegError {
    EegError::format(path, FORMAT, format!("element at byte {at}: {m}"))
}

fn is_v73(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(116)];
    let text = String::from_utf8_lossy(head);
    text.starts_with("MATLAB 7.3") || bytes.get(512..520) == Some(b"\x89HDF\r\n\x1a\n")
}

fn parse_top_level(ty: u32, data: &[u8], be: bool, vars: &mut Vec<(String, MatValue)>) -> Result<(), String> {
    match ty {
        MI_COMPRESSED => {
            let inflated = inflate(data)?;
            let mut r = Reader { buf: &inflated, pos: 0, be };
            while r.pos + 8 <= inflated.len() {
                let (ty, inner) = r.element()?;
                if ty == MI_MATRIX {
                    vars.push(parse_matrix(inner, be, 0)?);
                }
            }
            Ok(())
        }
        MI_MATRIX => {
            vars.push(parse_matrix(data, be, 0)?);
            Ok(())
        }
        // Anything else at top level (e.g. subsystem data) is not a variable.
        _ => Ok(()),
    }
}

fn inflate(data: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    flate2::read::ZlibDecoder::new(data)
        .take(MAX_INFLATED)
        .read_to_end(&mut out)
        .map_err(|e| format!("miCOMPRESSED element does not inflate: {e}"))?;
    Ok(out)
}

/// A position in a byte buffer; every read is bounds-checked and fails with a message.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    be: bool,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| {
            format!(
                "needs {n} bytes at offset {} but only {} remain (truncated?)",
                self.pos,
                self.buf.len().saturating_sub(self.pos)
            )
        })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b: [u8; 4] = self.take(4)?.try_into().map_err(|_| "short read".to_string())?;
        Ok(if self.be { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) })
    }
    /// A top-level element: no padding after it (compressed elements are not padded).
    fn top_level_element(&mut self) -> Result<(u32, &'a [u8]), String> {
        let ty = self.u32()?;
        let n = self.u32()? as usize;
        Ok((ty, self.take(n)?))
    }
    /// A nested element, in either the normal or the small (4-byte payload) format, padded to 8.
    fn element(&mut self) -> Result<(u32, &'a [u8]), String> {
        let first = self.u32()?;
        if first >> 16 != 0 {
            let ty = first & 0xffff;
            let n = (first >> 16) as usize;
            if n > 4 {
                return Err(format!("small data element claims {n} bytes (at most 4)"));
            }
            let payload = self.take(4)?;
            return Ok((ty, &payload[..n]));
        }
        let n = self.u32()? as usize;
        let data = self.take(n)?;
        let pad = (8 - n % 8) % 8;
        // The last element of a buffer may omit its padding; tolerate that.
        self.pos = (self.pos + pad).min(self.buf.len());
        Ok((first, data))
    }
}

fn parse_matrix(data: &[u8], be: bool, depth: usize) -> Result<(String, MatValue), String> {
    if depth > MAX_DEPTH {
        return Err(format!("nesting deeper than {MAX_DEPTH} levels"));
    }
    if data.is_empty() {
        // MATLAB writes empty cells' contents as a zero-length miMATRIX.
        return Ok((String::new(), MatValue::empty()));
    }
    let mut r = Reader { buf: data, pos: 0, be };
    let (fty, flags) = r.element()?;
    if fty != MI_UINT32 || flags.len() < 4 {
        return Err(format!("array flags: expected miUINT32 of 8 bytes, got type {fty} of {} bytes", flags.len()));
    }
    let f0 = read_u32_at(flags, be);
    let class = (f0 & 0xff) as u8;
    let complex = f0 & 0x0800 != 0;
    if class == 0 || class >= 16 {
        return Ok((String::new(), MatValue::Unsupported { class }));
    }
    let (dty, dim_bytes) = r.element()?;
    let dims = to_f64_vec(dty, dim_bytes, be)?.into_iter().map(|d| d.max(0.0) as usize).collect::<Vec<_>>();
    let (_, name_bytes) = r.element()?;
    let name = String::from_utf8_lossy(name_bytes).trim_end_matches('\0').to_string();
    let count = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).ok_or("dimensions overflow")?;
    let value = match class {
        MX_CELL => parse_cell(&mut r, dims, count, depth)?,
        MX_STRUCT => parse_struct(&mut r, dims, count, depth)?,
        MX_OBJECT => {
            let _class_name = r.element()?;
            parse_struct(&mut r, dims, count, depth)?
        }
        MX_CHAR => parse_char(&mut r, dims)?,
        5 => MatValue::Unsupported { class },
        _ => parse_numeric(&mut r, dims, count, complex)?,
    };
    Ok((name, value))
}

fn read_u32_at(b: &[u8], be: bool) -> u32 {
    let a = [b[0], b[1], b[2], b[3]];
    if be { u32::from_be_bytes(a) } else { u32::from_le_bytes(a) }
}

fn parse_cell(r: &mut Reader, dims: Vec<usize>, count: usize, depth: usize) -> Result<MatValue, String> {
    let mut items = Vec::with_capacity(count.min(1 << 16));
    for i in 0..count {
        let (ty, inner) = r.element().map_err(|m| format!("cell {i}: {m}"))?;
        if ty != MI_MATRIX {
            return Err(format!("cell {i}: expected miMATRIX, got type {ty}"));
        }
        items.push(parse_matrix(inner, r.be, depth + 1)?.1);
    }
    Ok(MatValue::Cell { dims, items })
}

fn parse_struct(r: &mut Reader, dims: Vec<usize>, count: usize, depth: usize) -> Result<MatValue, String> {
    let (lty, len_bytes) = r.element()?;
    let name_len = to_f64_vec(lty, len_bytes, r.be)?.first().copied().unwrap_or(0.0) as usize;
    let (_, names) = r.element()?;
    let fields: Vec<String> = if name_len == 0 {
        Vec::new()
    } else {
        names
            .chunks(name_len)
            .filter(|c| c.len() == name_len)
            .map(|c| String::from_utf8_lossy(c).trim_end_matches('\0').to_string())
            .collect()
    };
    let mut elems = Vec::with_capacity(count.min(1 << 16));
    for i in 0..count {
        let mut values = Vec::with_capacity(fields.len());
        for f in &fields {
            let (ty, inner) = r.element().map_err(|m| format!("struct element {i} field {f}: {m}"))?;
            if ty != MI_MATRIX {
                return Err(format!("struct element {i} field {f}: expected miMATRIX, got type {ty}"));
            }
            values.push(parse_matrix(inner, r.be, depth + 1)?.1);
        }
        elems.push(values);
    }
    Ok(MatValue::Struct { dims, fields, elems })
}

fn parse_char(r: &mut Reader, dims: Vec<usize>) -> Result<MatValue, String> {
    if r.pos >= r.buf.len() {
        return Ok(MatValue::Char { dims, chars: vec![] });
    }
    let (ty, data) = r.element()?;
    let chars: Vec<char> = match ty {
        MI_UTF8 => String::from_utf8_lossy(data).chars().collect(),
        MI_UINT16 | MI_UTF16 => {
            let units: Vec<u16> = data
                .chunks_exact(2)
                .map(|c| if r.be { u16::from_be_bytes([c[0], c[1]]) } else { u16::from_le_bytes([c[0], c[1]]) })
                .collect();
            char::decode_utf16(units).map(|c| c.unwrap_or('\u{fffd}')).collect()
        }
        MI_UTF32 | MI_UINT32 | MI_INT32 => to_f64_vec(MI_UINT32, data, r.be)?
            .into_iter()
            .map(|u| char::from_u32(u as u32).unwrap_or('\u{fffd}'))
            .collect(),
        MI_UINT8 | MI_INT8 => data.iter().map(|&b| b as char).collect(),
        other => return Err(format!("char array stored as unexpected type {other}")),
    };
    Ok(MatValue::Char { dims, chars })
}

fn parse_numeric(r: &mut Reader, dims: Vec<usize>, count: usize, complex: bool) -> Result<MatValue, String> {
    if r.pos >= r.buf.len() && count == 0 {
        return Ok(MatValue::Numeric { dims, data: vec![] });
    }
    let (ty, bytes) = r.element()?;
    let data = to_f64_vec(ty, bytes, r.be)?;
    if data.len() != count {
        return Err(format!("numeric array of dims {dims:?} should hold {count} values but holds {}", data.len()));
    }
    if complex {
        let _imag = r.element()?;
    }
    Ok(MatValue::Numeric { dims, data })
}

/// Converts a numeric data element of any MAT type to f64.
fn to_f64_vec(ty: u32, b: &[u8], be: bool) -> Result<Vec<f64>, String> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            b.chunks_exact($n)
                .map(|c| {
                    let a: [u8; $n] = c.try_into().unwrap_or([0u8; $n]);
                    (if be { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
                })
                .collect()
        };
    }
    let width = match ty {
        MI_INT8 | MI_UINT8 | MI_UTF8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
        other => return Err(format!("unknown numeric data type {other}")),
    };
    if !b.len().is_multiple_of(width) {
        return Err(format!("{} bytes is not a whole number of {width}-byte values", b.len()));
    }
    Ok(match ty {
        MI_INT8 => b.iter().map(|&x| x as i8 as f64).collect(),
        MI_UINT8 | MI_UTF8 => b.iter().map(|&x| x as f64).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        _ => conv!(u64, 8),
    })
}

// ---------------------------------------------------------------------------------------------
// Writing

/// Writes variables to a MAT v5 file (little-endian), each optionally zlib-compressed as
/// MATLAB's `save -v7` does. The header carries no timestamp, so output is byte-identical for
/// identical input.
pub fn write_mat_file(path: &Path, vars: &[(&str, MatValue)], compress: bool) -> Result<(), EegError> {
    let bytes = encode_mat(vars, compress).map_err(|e| EegError::io(path, e))?;
    std::fs::write(path, bytes).map_err(|e| EegError::io(path, e))
}

/// Encodes variables as MAT v5 bytes.
pub fn encode_mat(vars: &[(&str, MatValue)], compress: bool) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut text = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, written by make-paper eeg".to_vec();
    text.resize(116, b' ');
    out.extend_from_slice(&text);
    out.extend_from_slice(&[0u8; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for (name, value) in vars {
        let element = encode_matrix(name, value);
        if compress {
            let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
            enc.write_all(&element)?;
            let z = enc.finish()?;
            out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
            out.extend_from_slice(&(z.len() as u32).to_le_bytes());
            out.extend_from_slice(&z);
        } else {
            out.extend_from_slice(&element);
        }
    }
    Ok(out)
}

fn push_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    out.resize(out.len() + (8 - data.len() % 8) % 8, 0);
}

/// A full miMATRIX element (tag included) for one value.
fn encode_matrix(name: &str, value: &MatValue) -> Vec<u8> {
    let mut body = Vec::new();
    let (class, dims): (u8, &[usize]) = match value {
        MatValue::Numeric { dims, .. } => (MX_DOUBLE, dims),
        MatValue::Char { dims, .. } => (MX_CHAR, dims),
        MatValue::Cell { dims, .. } => (MX_CELL, dims),
        MatValue::Struct { dims, .. } => (MX_STRUCT, dims),
        MatValue::Unsupported { .. } => (MX_DOUBLE, &[0, 0]),
    };
    let mut flags = Vec::new();
    flags.extend_from_slice(&(class as u32).to_le_bytes());
    flags.extend_from_slice(&0u32.to_le_bytes());
    push_element(&mut body, MI_UINT32, &flags);
    let dim_bytes: Vec<u8> = dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect();
    push_element(&mut body, MI_INT32, &dim_bytes);
    push_element(&mut body, MI_INT8, name.as_bytes());
    match value {
        MatValue::Numeric { data, .. } => {
            let b: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
            push_element(&mut body, MI_DOUBLE, &b);
        }
        MatValue::Char { chars, .. } => {
            let s: String = chars.iter().collect();
            let b: Vec<u8> = s.encode_utf16().flat_map(|u| u.to_le_bytes()).collect();
            push_element(&mut body, MI_UINT16, &b);
        }
        MatValue::Cell { items, .. } => {
            for it in items {
                body.extend_from_slice(&encode_matrix("", it));
            }
        }
        MatValue::Struct { fields, elems, .. } => encode_struct_body(&mut body, fields, elems),
        MatValue::Unsupported { .. } => push_element(&mut body, MI_DOUBLE, &[]),
    }
    let mut out = Vec::with_capacity(body.len() + 8);
    out.extend_from_slice(&MI_MATRIX.to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

fn encode_struct_body(body: &mut Vec<u8>, fields: &[String], elems: &[Vec<MatValue>]) {
    let name_len = fields.iter().map(|f| f.len() + 1).max().unwrap_or(1).max(32);
    push_element(body, MI_INT32, &(name_len as i32).to_le_bytes());
    let mut names = Vec::new();
    for f in fields {
        let mut b = f.as_bytes().to_vec();
        b.resize(name_len, 0);
        names.extend_from_slice(&b);
    }
    push_element(body, MI_INT8, &names);
    for e in elems {
        for v in e {
            body.extend_from_slice(&encode_matrix("", v));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<(&'static str, MatValue)> {
        let cell = MatValue::Cell { dims: vec![1, 2], items: vec![MatValue::string("a"), MatValue::empty()] };
        let arr = MatValue::Struct {
            dims: vec![1, 2],
            fields: vec!["labels".into(), "x".into()],
            elems: vec![
                vec![MatValue::string("Fp1"), MatValue::scalar(1.5)],
                vec![MatValue::string("µV ok"), MatValue::Numeric { dims: vec![2, 2], data: vec![1.0, 2.0, 3.0, 4.0] }],
            ],
        };
        vec![("s", MatValue::struct1(vec![("c", cell), ("arr", arr)])), ("n", MatValue::scalar(-2.0))]
    }

    #[test]
    fn encode_then_parse_round_trips_plain_and_compressed() {
        for compress in [false, true] {
            let bytes = encode_mat(&sample(), compress).unwrap();
            assert_eq!(&bytes[126..128], b"IM");
            let vars = parse_mat(&bytes, Path::new("t.mat")).unwrap();
            let want: Vec<(String, MatValue)> = sample().into_iter().map(|(n, v)| (n.to_string(), v)).collect();
            assert_eq!(vars, want, "compress = {compress}");
        }
    }

    #[test]
    fn small_element_format_is_read() {
        // A 1x1 double stored as miUINT8 in the 4-byte small format, as MATLAB does for
        // small integers: tag = (nbytes << 16) | type.
        let mut body = Vec::new();
        push_element(&mut body, MI_UINT32, &[6, 0, 0, 0, 0, 0, 0, 0]);
        push_element(&mut body, MI_INT32, &[1, 0, 0, 0, 1, 0, 0, 0]);
        body.extend_from_slice(&((1u32 << 16) | MI_INT8).to_le_bytes());
        body.extend_from_slice(b"k\0\0\0");
        body.extend_from_slice(&((1u32 << 16) | MI_UINT8).to_le_bytes());
        body.extend_from_slice(&[7, 0, 0, 0]);
        let mut file = encode_mat(&[], false).unwrap();
        file.extend_from_slice(&MI_MATRIX.to_le_bytes());
        file.extend_from_slice(&(body.len() as u32).to_le_bytes());
        file.extend_from_slice(&body);
        let vars = parse_mat(&file, Path::new("t.mat")).unwrap();
        assert_eq!(vars, vec![("k".to_string(), MatValue::scalar(7.0))]);
    }
}
