//! A reader for exactly the Python pickles that pose estimators write: dicts, lists and
//! tuples of numbers, strings and numpy arrays, as `pickle.dump`, `np.save` (object
//! arrays, as in ROMP's `.npz`) and `joblib.dump` write them (joblib puts each array's
//! raw bytes into the stream right after a `NumpyArrayWrapper` record, which plain
//! pickle cannot read; with `compress=` the whole file is one zlib or gzip stream).
//!
//! No Python code is run and no class is imported: a pickle is only a stack program, and
//! the few constructors that matter (numpy's `_reconstruct`, `_frombuffer`, `dtype`,
//! `scalar`, joblib's wrapper, `_codecs.encode`, `OrderedDict`) are recognised by name;
//! any other object becomes an opaque [`Value::Object`] that the importers ignore.

use anyhow::{anyhow, bail, Context, Result};
use std::cell::RefCell;
use std::io::Read;
use std::path::Path;
use std::rc::Rc;

/// Numbers of a numpy array, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// Every numeric dtype (bool, ints, floats) as f64.
    Numbers(Vec<f64>),
    /// dtype object: the Python values.
    Objects(Vec<Value>),
}

/// A numpy array.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub shape: Vec<usize>,
    pub data: ArrayData,
}

/// A Python value as read from a pickle.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Array(NdArray),
    /// Anything else (a class instance, a function reference), by its class name.
    Object(String),
}

impl Value {
    /// The entry of a dict with a string (or integer) key.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .find(|(k, _)| match k {
                    Value::Str(s) => s == key,
                    Value::Int(i) => i.to_string() == key,
                    _ => false,
                })
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// A short description of the type, for errors.
    pub fn kind(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "a bool".into(),
            Value::Int(_) => "an int".into(),
            Value::Float(_) => "a float".into(),
            Value::Str(_) => "a string".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::List(v) => format!("a list of {}", v.len()),
            Value::Tuple(v) => format!("a tuple of {}", v.len()),
            Value::Dict(v) => format!("a dict of {} keys", v.len()),
            Value::Array(a) => format!("an array of shape {:?}", a.shape),
            Value::Object(c) => format!("a {c} object"),
        }
    }

    /// Numbers of an array, a number, or a (nested) list or tuple of numbers, with the
    /// shape they have; `None` for anything else.
    pub fn numbers(&self) -> Option<(Vec<usize>, Vec<f64>)> {
        match self {
            Value::Int(i) => Some((vec![], vec![*i as f64])),
            Value::Float(f) => Some((vec![], vec![*f])),
            Value::Bool(b) => Some((vec![], vec![*b as u8 as f64])),
            Value::Array(NdArray {
                shape,
                data: ArrayData::Numbers(d),
            }) => Some((shape.clone(), d.clone())),
            Value::Array(NdArray {
                shape,
                data: ArrayData::Objects(items),
            }) => {
                let mut data = Vec::with_capacity(items.len());
                for item in items {
                    let (s, d) = item.numbers()?;
                    if !s.is_empty() {
                        return None;
                    }
                    data.extend(d);
                }
                Some((shape.clone(), data))
            }
            Value::List(items) | Value::Tuple(items) => {
                let mut inner: Option<Vec<usize>> = None;
                let mut data = Vec::new();
                for item in items {
                    let (s, d) = item.numbers()?;
                    if inner.get_or_insert_with(|| s.clone()) != &s {
                        return None;
                    }
                    data.extend(d);
                }
                let mut shape = vec![items.len()];
                shape.extend(inner.unwrap_or_default());
                Some((shape, data))
            }
            _ => None,
        }
    }

    /// The items of a list, tuple or object array.
    pub fn items(&self) -> Option<&[Value]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            Value::Array(NdArray {
                data: ArrayData::Objects(v),
                ..
            }) => Some(v),
            _ => None,
        }
    }
}

/// Reads a pickle file (plain, joblib, or joblib compressed with zlib or gzip).
pub fn read_pickle_file(path: &Path) -> Result<Value> {
    let size = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    if size > MAX_INFLATED {
        bail!(
            "{}: {size} bytes, more than the {MAX_INFLATED} an estimator's output may have",
            path.display()
        );
    }
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    read_pickle_bytes(&bytes).with_context(|| format!("{}: not a readable pickle", path.display()))
}

/// Reads pickle bytes, decompressing joblib's zlib or gzip files first.
pub fn read_pickle_bytes(bytes: &[u8]) -> Result<Value> {
    let inflated;
    let bytes = match bytes {
        [0x78, second, ..] if (0x78u16 * 256 + *second as u16).is_multiple_of(31) => {
            inflated = inflate(flate2::read::ZlibDecoder::new(bytes))?;
            &inflated[..]
        }
        [0x1f, 0x8b, ..] => {
            inflated = inflate(flate2::read::GzDecoder::new(bytes))?;
            &inflated[..]
        }
        [b'Z', b'F', ..] => bail!(
            "a joblib file from joblib < 0.10 (zlib 'ZF' format), which is not supported; \
             re-save it with a current joblib"
        ),
        [0xfd, b'7', b'z', b'X', b'Z', ..]
        | [b'B', b'Z', b'h', ..]
        | [0x04, 0x22, 0x4d, 0x18, ..] => {
            bail!("compressed with xz, bz2 or lz4; re-save it with joblib.dump(..., compress=3) (zlib) or uncompressed")
        }
        _ => bytes,
    };
    let mut reader = Unpickler { bytes, pos: 0 };
    reader.load(0)
}

/// A decompressed file may not exceed this (the estimators' files are megabytes).
const MAX_INFLATED: u64 = 4 << 30;

fn inflate(mut decoder: impl Read) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    (&mut decoder)
        .take(MAX_INFLATED + 1)
        .read_to_end(&mut out)
        .context("corrupt compressed data")?;
    if out.len() as u64 > MAX_INFLATED {
        bail!("decompresses to more than {MAX_INFLATED} bytes");
    }
    Ok(out)
}

/// A numpy dtype: kind and item size (`f`, 8), byte order `<`, `>` or `|`.
#[derive(Debug, Clone, PartialEq)]
struct Dtype {
    kind: char,
    size: usize,
    big_endian: bool,
}

impl Dtype {
    fn parse(descr: &str) -> Result<Dtype> {
        let (big_endian, rest) = match descr.as_bytes().first() {
            Some(b'>') => (true, &descr[1..]),
            Some(b'<' | b'|' | b'=') => (false, &descr[1..]),
            _ => (false, descr),
        };
        let named = match rest {
            "float64" | "double" => Some(('f', 8)),
            "float32" => Some(('f', 4)),
            "float16" => Some(('f', 2)),
            "int64" => Some(('i', 8)),
            "int32" => Some(('i', 4)),
            "int16" => Some(('i', 2)),
            "int8" => Some(('i', 1)),
            "uint8" => Some(('u', 1)),
            "uint16" => Some(('u', 2)),
            "uint32" => Some(('u', 4)),
            "uint64" => Some(('u', 8)),
            "bool" | "?" => Some(('b', 1)),
            "object" | "O" | "O8" => Some(('O', 8)),
            _ => None,
        };
        let (kind, size) = match named {
            Some(n) => n,
            None => {
                let kind = rest.chars().next().ok_or_else(|| anyhow!("empty dtype"))?;
                let size: usize = rest[1..]
                    .parse()
                    .map_err(|_| anyhow!("unsupported numpy dtype {descr:?}"))?;
                (kind, size)
            }
        };
        if !matches!(
            (kind, size),
            ('f', 2 | 4 | 8) | ('i' | 'u', 1 | 2 | 4 | 8) | ('b', 1) | ('O', _) | ('U' | 'S', _)
        ) {
            bail!("unsupported numpy dtype {descr:?}");
        }
        Ok(Dtype {
            kind,
            size,
            big_endian,
        })
    }

    fn item_bytes(&self) -> usize {
        match self.kind {
            'U' => 4 * self.size,
            'O' => 0,
            _ => self.size,
        }
    }

    /// Decodes `count` items of raw bytes to f64 (strings are refused).
    fn decode(&self, raw: &[u8], count: usize) -> Result<Vec<f64>> {
        let n = self.item_bytes();
        if matches!(self.kind, 'U' | 'S' | 'O') {
            bail!("an array of strings or objects where numbers were expected");
        }
        if raw.len() < n * count {
            bail!("array data is {} bytes, {} expected", raw.len(), n * count);
        }
        Ok(raw[..n * count]
            .chunks_exact(n)
            .map(|c| {
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(c);
                if self.big_endian {
                    b[..n].reverse();
                }
                match (self.kind, n) {
                    ('f', 8) => f64::from_le_bytes(b),
                    ('f', 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    ('f', 2) => half_to_f64(u16::from_le_bytes([b[0], b[1]])),
                    ('i', _) => {
                        let shift = 64 - 8 * n as u32;
                        ((i64::from_le_bytes(b) << shift) >> shift) as f64
                    }
                    _ => u64::from_le_bytes(b) as f64,
                }
            })
            .collect())
    }
}

fn half_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        e => (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// Values while unpickling: containers are shared, as the memo may refer to them.
#[derive(Debug, Clone)]
enum V {
    Plain(Value),
    List(Rc<RefCell<Vec<V>>>),
    Tuple(Vec<V>),
    Dict(Rc<RefCell<Vec<(V, V)>>>),
    Global(String, String),
    Dtype(Dtype),
    /// numpy `_reconstruct(ndarray, ...)`: waits for its BUILD state.
    PendingArray,
    /// joblib's `NumpyArrayWrapper()`: waits for its BUILD state.
    JoblibWrapper,
    Object(Rc<RefCell<String>>),
}

impl V {
    fn freeze(&self, depth: usize) -> Result<Value> {
        if depth > 100 {
            bail!("nested more than 100 levels deep (or self-referencing)");
        }
        Ok(match self {
            V::Plain(v) => v.clone(),
            V::List(l) => Value::List(
                l.borrow()
                    .iter()
                    .map(|v| v.freeze(depth + 1))
                    .collect::<Result<_>>()?,
            ),
            V::Tuple(t) => Value::Tuple(
                t.iter()
                    .map(|v| v.freeze(depth + 1))
                    .collect::<Result<_>>()?,
            ),
            V::Dict(d) => Value::Dict(
                d.borrow()
                    .iter()
                    .map(|(k, v)| Ok((k.freeze(depth + 1)?, v.freeze(depth + 1)?)))
                    .collect::<Result<_>>()?,
            ),
            V::Global(m, n) => Value::Object(format!("{m}.{n}")),
            V::Dtype(_) => Value::Object("numpy.dtype".into()),
            V::PendingArray | V::JoblibWrapper => Value::Object("numpy.ndarray".into()),
            V::Object(c) => Value::Object(c.borrow().clone()),
        })
    }

    fn str(&self) -> Option<String> {
        match self {
            V::Plain(Value::Str(s)) => Some(s.clone()),
            _ => None,
        }
    }

    fn int(&self) -> Option<i64> {
        match self {
            V::Plain(Value::Int(i)) => Some(*i),
            V::Plain(Value::Bool(b)) => Some(*b as i64),
            _ => None,
        }
    }

    fn tuple_items(&self) -> Option<Vec<V>> {
        match self {
            V::Tuple(t) => Some(t.clone()),
            V::List(l) => Some(l.borrow().clone()),
            _ => None,
        }
    }

    fn dict_get(&self, key: &str) -> Option<V> {
        match self {
            V::Dict(d) => d
                .borrow()
                .iter()
                .find(|(k, _)| k.str().as_deref() == Some(key))
                .map(|(_, v)| v.clone()),
            _ => None,
        }
    }
}

fn is_numpy(module: &str) -> bool {
    matches!(
        module,
        "numpy.core.multiarray"
            | "numpy._core.multiarray"
            | "numpy.core.numeric"
            | "numpy._core.numeric"
            | "numpy"
    )
}

struct Unpickler<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Unpickler<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if n > self.bytes.len() - self.pos {
            bail!(
                "truncated: {n} bytes wanted at offset {}, {} left",
                self.pos,
                self.bytes.len() - self.pos
            );
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<usize> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }

    fn u64(&mut self) -> Result<usize> {
        let b = self.take(8)?;
        usize::try_from(u64::from_le_bytes(b.try_into().unwrap()))
            .map_err(|_| anyhow!("length too large"))
    }

    fn line(&mut self) -> Result<&'a str> {
        let rest = &self.bytes[self.pos..];
        let end = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| anyhow!("truncated: no end of line at offset {}", self.pos))?;
        let s = std::str::from_utf8(&rest[..end]).context("a text opcode that is not UTF-8")?;
        self.pos += end + 1;
        Ok(s)
    }

    fn utf8(&mut self, n: usize) -> Result<V> {
        let b = self.take(n)?;
        Ok(V::Plain(Value::Str(
            std::str::from_utf8(b)
                .context("a string that is not UTF-8")?
                .to_string(),
        )))
    }

    /// Runs one pickle program from the current position to its STOP.
    fn load(&mut self, depth: usize) -> Result<Value> {
        if depth > 8 {
            bail!("pickles nested more than 8 deep");
        }
        let mut stack: Vec<V> = Vec::new();
        let mut marks: Vec<usize> = Vec::new();
        let mut memo: std::collections::HashMap<usize, V> = std::collections::HashMap::new();
        macro_rules! pop {
            () => {
                stack
                    .pop()
                    .ok_or_else(|| anyhow!("stack underflow at offset {}", self.pos))?
            };
        }
        macro_rules! pop_mark {
            () => {{
                let m = marks
                    .pop()
                    .ok_or_else(|| anyhow!("no MARK at offset {}", self.pos))?;
                if m > stack.len() {
                    bail!("bad MARK at offset {}", self.pos);
                }
                stack.split_off(m)
            }};
        }
        loop {
            let at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        bail!("pickle protocol {proto} is newer than 5");
                    }
                }
                0x95 => {
                    self.u64()?;
                }
                b'.' => {
                    let top = pop!();
                    return top.freeze(0);
                }
                b'(' => marks.push(stack.len()),
                b'0' => {
                    pop!();
                }
                b'1' => {
                    let _ = pop_mark!();
                }
                b'2' => {
                    let top = stack.last().cloned().ok_or_else(|| anyhow!("DUP on empty stack"))?;
                    stack.push(top);
                }
                b'N' => stack.push(V::Plain(Value::None)),
                0x88 => stack.push(V::Plain(Value::Bool(true))),
                0x89 => stack.push(V::Plain(Value::Bool(false))),
                b'J' => {
                    let b = self.take(4)?;
                    stack.push(V::Plain(Value::Int(i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as i64)));
                }
                b'K' => {
                    let v = self.u8()?;
                    stack.push(V::Plain(Value::Int(v as i64)));
                }
                b'M' => {
                    let b = self.take(2)?;
                    stack.push(V::Plain(Value::Int(u16::from_le_bytes([b[0], b[1]]) as i64)));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? as usize } else { self.u32()? };
                    let b = self.take(n)?;
                    if n > 8 {
                        // Beyond i64: kept as a float (never an index or a count here).
                        let mut v = 0f64;
                        for &byte in b.iter().rev() {
                            v = v * 256.0 + byte as f64;
                        }
                        if b.last().is_some_and(|&x| x & 0x80 != 0) {
                            v -= 2f64.powi(8 * n as i32);
                        }
                        stack.push(V::Plain(Value::Float(v)));
                    } else {
                        let mut buf = [0u8; 8];
                        buf[..n].copy_from_slice(b);
                        let shift = 64 - 8 * n as u32;
                        let v = if n == 0 { 0 } else { (i64::from_le_bytes(buf) << shift) >> shift };
                        stack.push(V::Plain(Value::Int(v)));
                    }
                }
                b'I' | b'L' => {
                    let line = self.line()?.trim_end_matches('L');
                    stack.push(V::Plain(match line {
                        "01" => Value::Bool(true),
                        "00" => Value::Bool(false),
                        _ => Value::Int(line.parse().with_context(|| format!("bad INT {line:?}"))?),
                    }));
                }
                b'G' => {
                    let b = self.take(8)?;
                    stack.push(V::Plain(Value::Float(f64::from_be_bytes(b.try_into().unwrap()))));
                }
                b'F' => {
                    let line = self.line()?;
                    stack.push(V::Plain(Value::Float(line.parse().with_context(|| format!("bad FLOAT {line:?}"))?)));
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.utf8(n)?;
                    stack.push(v);
                }
                b'X' => {
                    let n = self.u32()?;
                    let v = self.utf8(n)?;
                    stack.push(v);
                }
                0x8d => {
                    let n = self.u64()?;
                    let v = self.utf8(n)?;
                    stack.push(v);
                }
                b'V' => {
                    let line = self.line()?;
                    stack.push(V::Plain(Value::Str(line.to_string())));
                }
                b'S' => {
                    let line = self.line()?;
                    let s = line.trim_matches(|c| c == '\'' || c == '"');
                    stack.push(V::Plain(Value::Bytes(s.as_bytes().to_vec())));
                }
                b'T' | b'B' | b'U' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'T' | b'B' => self.u32()?,
                        b'U' | b'C' => self.u8()? as usize,
                        _ => self.u64()?,
                    };
                    let b = self.take(n)?;
                    stack.push(V::Plain(Value::Bytes(b.to_vec())));
                }
                0x97 | 0x98 => bail!("out-of-band buffers (pickle protocol 5 with buffer_callback) are not supported"),
                b']' => stack.push(V::List(Rc::new(RefCell::new(Vec::new())))),
                b'}' => stack.push(V::Dict(Rc::new(RefCell::new(Vec::new())))),
                b')' => stack.push(V::Tuple(Vec::new())),
                0x8f => stack.push(V::List(Rc::new(RefCell::new(Vec::new())))),
                b'l' => {
                    let items = pop_mark!();
                    stack.push(V::List(Rc::new(RefCell::new(items))));
                }
                b't' => {
                    let items = pop_mark!();
                    stack.push(V::Tuple(items));
                }
                0x91 => {
                    let items = pop_mark!();
                    stack.push(V::List(Rc::new(RefCell::new(items))));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if stack.len() < n {
                        bail!("stack underflow at offset {at}");
                    }
                    let items = stack.split_off(stack.len() - n);
                    stack.push(V::Tuple(items));
                }
                b'd' => {
                    let items = pop_mark!();
                    let pairs = pairs(items, at)?;
                    stack.push(V::Dict(Rc::new(RefCell::new(pairs))));
                }
                b'a' => {
                    let v = pop!();
                    match stack.last() {
                        Some(V::List(l)) => l.borrow_mut().push(v),
                        _ => bail!("APPEND to a non-list at offset {at}"),
                    }
                }
                b'e' | 0x90 => {
                    let items = pop_mark!();
                    match stack.last() {
                        Some(V::List(l)) => l.borrow_mut().extend(items),
                        Some(V::Object(_)) => {}
                        _ => bail!("APPENDS to a non-list at offset {at}"),
                    }
                }
                b's' => {
                    let v = pop!();
                    let k = pop!();
                    match stack.last() {
                        Some(V::Dict(d)) => d.borrow_mut().push((k, v)),
                        Some(V::Object(_)) => {}
                        _ => bail!("SETITEM on a non-dict at offset {at}"),
                    }
                }
                b'u' => {
                    let items = pop_mark!();
                    let new = pairs(items, at)?;
                    match stack.last() {
                        Some(V::Dict(d)) => d.borrow_mut().extend(new),
                        Some(V::Object(_)) => {}
                        _ => bail!("SETITEMS on a non-dict at offset {at}"),
                    }
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    stack.push(V::Global(module, name));
                }
                0x93 => {
                    let name = pop!();
                    let module = pop!();
                    match (module.str(), name.str()) {
                        (Some(m), Some(n)) => stack.push(V::Global(m, n)),
                        _ => bail!("STACK_GLOBAL without two strings at offset {at}"),
                    }
                }
                b'R' => {
                    let args = pop!();
                    let callable = pop!();
                    let v = self.call(callable, args, at)?;
                    stack.push(v);
                }
                0x81 => {
                    let _args = pop!();
                    let class = pop!();
                    stack.push(new_object(&class));
                }
                0x92 => {
                    let _kwargs = pop!();
                    let _args = pop!();
                    let class = pop!();
                    stack.push(new_object(&class));
                }
                b'o' => {
                    let mut items = pop_mark!();
                    if items.is_empty() {
                        bail!("OBJ without a class at offset {at}");
                    }
                    let class = items.remove(0);
                    stack.push(new_object(&class));
                }
                b'i' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    let _ = pop_mark!();
                    stack.push(new_object(&V::Global(module, name)));
                }
                b'b' => {
                    let state = pop!();
                    let target = pop!();
                    let built = self.build(target, state, depth, at)?;
                    stack.push(built);
                }
                b'p' => {
                    let i: usize = self.line()?.parse().context("bad PUT")?;
                    memo.insert(i, stack.last().cloned().ok_or_else(|| anyhow!("PUT on empty stack"))?);
                }
                b'q' | b'r' => {
                    let i = if op == b'q' { self.u8()? as usize } else { self.u32()? };
                    memo.insert(i, stack.last().cloned().ok_or_else(|| anyhow!("PUT on empty stack"))?);
                }
                0x94 => {
                    let i = memo.len();
                    memo.insert(i, stack.last().cloned().ok_or_else(|| anyhow!("MEMOIZE on empty stack"))?);
                }
                b'g' | b'h' | b'j' => {
                    let i = match op {
                        b'g' => self.line()?.parse().context("bad GET")?,
                        b'h' => self.u8()? as usize,
                        _ => self.u32()?,
                    };
                    let v = memo.get(&i).cloned().ok_or_else(|| anyhow!("GET of unknown memo {i} at offset {at}"))?;
                    stack.push(v);
                }
                b'P' | b'Q' | 0x82..=0x84 => bail!("persistent ids and extension codes are not supported (offset {at})"),
                other => bail!("unknown pickle opcode 0x{other:02x} at offset {at}"),
            }
        }
    }

    /// REDUCE: the constructors that matter, by name; anything else is opaque.
    fn call(&mut self, callable: V, args: V, at: usize) -> Result<V> {
        let V::Global(module, name) = &callable else {
            return Ok(V::Object(Rc::new(RefCell::new("call".into()))));
        };
        let args = args.tuple_items().unwrap_or_default();
        Ok(match (module.as_str(), name.as_str()) {
            (m, "_reconstruct") if is_numpy(m) => V::PendingArray,
            (m, "dtype") if is_numpy(m) => {
                let descr = args
                    .first()
                    .and_then(V::str)
                    .ok_or_else(|| anyhow!("numpy.dtype without a name at offset {at}"))?;
                V::Dtype(Dtype::parse(&descr)?)
            }
            (m, "scalar") if is_numpy(m) => {
                let dtype = match args.first() {
                    Some(V::Dtype(d)) => d.clone(),
                    _ => bail!("numpy scalar without a dtype at offset {at}"),
                };
                let raw = match args.get(1) {
                    Some(V::Plain(Value::Bytes(b))) => b.clone(),
                    _ => bail!("numpy scalar without bytes at offset {at}"),
                };
                let v = dtype.decode(&raw, 1)?[0];
                V::Plain(if dtype.kind == 'f' {
                    Value::Float(v)
                } else {
                    Value::Int(v as i64)
                })
            }
            (m, "_frombuffer") if is_numpy(m) => {
                let raw = match args.first() {
                    Some(V::Plain(Value::Bytes(b))) => b.clone(),
                    _ => bail!("numpy _frombuffer without bytes at offset {at}"),
                };
                let dtype = match args.get(1) {
                    Some(V::Dtype(d)) => d.clone(),
                    _ => bail!("numpy _frombuffer without a dtype at offset {at}"),
                };
                let shape = shape_of(args.get(2), at)?;
                let fortran = args.get(3).and_then(V::str).as_deref() == Some("F");
                V::Plain(Value::Array(numeric_array(&dtype, &raw, shape, fortran)?))
            }
            ("_codecs", "encode") => {
                let s = args.first().and_then(V::str).unwrap_or_default();
                V::Plain(Value::Bytes(s.chars().map(|c| c as u32 as u8).collect()))
            }
            ("collections", "OrderedDict") | ("builtins", "dict") => {
                V::Dict(Rc::new(RefCell::new(Vec::new())))
            }
            ("builtins", "set") | ("builtins", "frozenset") | ("builtins", "list") => {
                let items = args.first().and_then(V::tuple_items).unwrap_or_default();
                V::List(Rc::new(RefCell::new(items)))
            }
            ("builtins", "bytearray") | ("__builtin__", "bytearray") => match args.first() {
                Some(V::Plain(Value::Bytes(b))) => V::Plain(Value::Bytes(b.clone())),
                _ => V::Plain(Value::Bytes(Vec::new())),
            },
            _ => V::Object(Rc::new(RefCell::new(format!("{module}.{name}")))),
        })
    }

    /// BUILD: numpy arrays get their data, joblib's wrapper reads its array from the
    /// stream right after this opcode, dtypes get their byte order; others are opaque.
    fn build(&mut self, target: V, state: V, depth: usize, at: usize) -> Result<V> {
        match target {
            V::PendingArray => {
                let s = state
                    .tuple_items()
                    .ok_or_else(|| anyhow!("numpy array state is not a tuple at offset {at}"))?;
                if s.len() != 5 {
                    bail!(
                        "numpy array state has {} items, 5 expected, at offset {at}",
                        s.len()
                    );
                }
                let shape = shape_of(Some(&s[1]), at)?;
                let dtype = match &s[2] {
                    V::Dtype(d) => d.clone(),
                    _ => bail!("numpy array state without a dtype at offset {at}"),
                };
                let fortran = s[3].int() == Some(1);
                match &s[4] {
                    V::Plain(Value::Bytes(raw)) => Ok(V::Plain(Value::Array(numeric_array(
                        &dtype, raw, shape, fortran,
                    )?))),
                    V::Plain(Value::Str(text)) => {
                        let raw: Vec<u8> = text.chars().map(|c| c as u32 as u8).collect();
                        Ok(V::Plain(Value::Array(numeric_array(
                            &dtype, &raw, shape, fortran,
                        )?)))
                    }
                    list @ V::List(_) => {
                        let items: Vec<Value> = list
                            .tuple_items()
                            .unwrap_or_default()
                            .iter()
                            .map(|v| v.freeze(1))
                            .collect::<Result<_>>()?;
                        if items.len() != shape.iter().product::<usize>() {
                            bail!(
                                "object array of shape {shape:?} holds {} items",
                                items.len()
                            );
                        }
                        Ok(V::Plain(Value::Array(NdArray {
                            shape,
                            data: ArrayData::Objects(items),
                        })))
                    }
                    _ => bail!("numpy array data of an unknown kind at offset {at}"),
                }
            }
            V::JoblibWrapper => {
                let shape = shape_of(state.dict_get("shape").as_ref(), at)?;
                let dtype = match state.dict_get("dtype") {
                    Some(V::Dtype(d)) => d,
                    _ => bail!("joblib array without a dtype at offset {at}"),
                };
                let fortran = state.dict_get("order").and_then(|v| v.str()).as_deref() == Some("F");
                if dtype.kind == 'O' {
                    let inner = self.load(depth + 1)?;
                    return Ok(V::Plain(inner));
                }
                if let Some(alignment) = state.dict_get("numpy_array_alignment_bytes") {
                    if alignment.int().is_some() {
                        let padding = self.u8()? as usize;
                        self.take(padding)?;
                    }
                }
                let count: usize = shape
                    .iter()
                    .try_fold(1usize, |a, &b| a.checked_mul(b))
                    .ok_or_else(|| anyhow!("array shape {shape:?} overflows"))?;
                let n = count
                    .checked_mul(dtype.item_bytes())
                    .ok_or_else(|| anyhow!("array too large"))?;
                let raw = self.take(n)?;
                Ok(V::Plain(Value::Array(numeric_array(
                    &dtype, raw, shape, fortran,
                )?)))
            }
            V::Dtype(mut d) => {
                if let Some(order) = state.tuple_items().and_then(|s| s.get(1).and_then(V::str)) {
                    d.big_endian = order == ">";
                }
                Ok(V::Dtype(d))
            }
            V::Dict(d) => {
                if let V::Dict(s) = &state {
                    let extra = s.borrow().clone();
                    d.borrow_mut().extend(extra);
                }
                Ok(V::Dict(d))
            }
            other => Ok(other),
        }
    }
}

fn new_object(class: &V) -> V {
    match class {
        V::Global(m, n) if m == "joblib.numpy_pickle" && n == "NumpyArrayWrapper" => {
            V::JoblibWrapper
        }
        V::Global(m, n)
            if (m == "collections" && n == "OrderedDict") || (m == "builtins" && n == "dict") =>
        {
            V::Dict(Rc::new(RefCell::new(Vec::new())))
        }
        V::Global(m, n) => V::Object(Rc::new(RefCell::new(format!("{m}.{n}")))),
        _ => V::Object(Rc::new(RefCell::new("object".into()))),
    }
}

fn pairs(items: Vec<V>, at: usize) -> Result<Vec<(V, V)>> {
    if !items.len().is_multiple_of(2) {
        bail!("odd number of dict items at offset {at}");
    }
    let mut out = Vec::with_capacity(items.len() / 2);
    let mut it = items.into_iter();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

fn shape_of(v: Option<&V>, at: usize) -> Result<Vec<usize>> {
    let items = v
        .and_then(V::tuple_items)
        .ok_or_else(|| anyhow!("array without a shape tuple at offset {at}"))?;
    items
        .iter()
        .map(|d| {
            d.int()
                .and_then(|i| usize::try_from(i).ok())
                .ok_or_else(|| anyhow!("bad array dimension at offset {at}"))
        })
        .collect()
}

fn numeric_array(dtype: &Dtype, raw: &[u8], shape: Vec<usize>, fortran: bool) -> Result<NdArray> {
    let count: usize = shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or_else(|| anyhow!("array shape {shape:?} overflows"))?;
    let mut data = dtype.decode(raw, count)?;
    if fortran && shape.len() > 1 {
        // Column-major storage: element (i0, …, ik) sits at Σ i_j · Π_{l<j} n_l.
        let mut c = vec![0.0; count];
        let mut index = vec![0usize; shape.len()];
        for value in c.iter_mut() {
            let mut offset = 0;
            let mut stride = 1;
            for (i, n) in index.iter().zip(&shape) {
                offset += i * stride;
                stride *= n;
            }
            *value = data[offset];
            for k in (0..shape.len()).rev() {
                index[k] += 1;
                if index[k] < shape[k] {
                    break;
                }
                index[k] = 0;
            }
        }
        data = c;
    }
    Ok(NdArray {
        shape,
        data: ArrayData::Numbers(data),
    })
}

/// Reads the object (or numeric) array stored under `name` in an `.npz` written by
/// `np.savez` (ROMP saves `results=dict`, an object array whose data is a pickle).
pub fn read_npz_entry(path: &Path, name: &str) -> Result<Option<Value>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not an .npz (zip) file", path.display()))?;
    let entry_name = format!("{name}.npy");
    let mut entry = match zip.by_name(&entry_name) {
        Ok(e) => e,
        Err(zip::result::ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(anyhow!("{}: cannot read {entry_name}: {e}", path.display())),
    };
    let mut bytes = Vec::new();
    (&mut entry)
        .take(MAX_INFLATED + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("{}: cannot read {entry_name}", path.display()))?;
    parse_npy(&bytes)
        .with_context(|| format!("{}: key {name:?}", path.display()))
        .map(Some)
}

/// The names of the arrays in an `.npz`.
pub fn npz_keys(path: &Path) -> Result<Vec<String>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("{}: not an .npz (zip) file", path.display()))?;
    Ok(zip
        .file_names()
        .map(|n| n.trim_end_matches(".npy").to_string())
        .collect())
}

fn parse_npy(bytes: &[u8]) -> Result<Value> {
    if !bytes.starts_with(b"\x93NUMPY") || bytes.len() < 10 {
        bail!("not a .npy array");
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!(".npy version {v} is not supported"),
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| anyhow!("truncated .npy header"))?;
    let header = String::from_utf8_lossy(header);
    let body = &bytes[start + header_len..];
    let field = |key: &str| -> Option<String> {
        let i = header.find(&format!("'{key}'"))? + key.len() + 2;
        let rest = header[i..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest.to_string())
    };
    let descr = field("descr").ok_or_else(|| anyhow!(".npy header without descr"))?;
    let descr = descr.trim_start_matches('\'');
    let descr = &descr[..descr.find('\'').ok_or_else(|| anyhow!("bad descr"))?];
    let fortran = field("fortran_order").is_some_and(|f| f.starts_with("True"));
    let shape_text = field("shape").ok_or_else(|| anyhow!(".npy header without shape"))?;
    let inner = shape_text.trim_start_matches('(');
    let inner = &inner[..inner.find(')').ok_or_else(|| anyhow!("bad shape"))?];
    let shape: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| anyhow!("bad shape {shape_text:?}")))
        .collect::<Result<_>>()?;
    let dtype = Dtype::parse(descr)?;
    if dtype.kind == 'O' {
        let mut reader = Unpickler {
            bytes: body,
            pos: 0,
        };
        return reader.load(0);
    }
    Ok(Value::Array(numeric_array(&dtype, body, shape, fortran)?))
}
