//! A pickle reader that runs no pickle code.
//!
//! RLBench and PerAct2 keep each episode's low-dimensional record as a pickled `Demo`. Loading it
//! with Python's `pickle` runs whatever the file names, so ropa reads the byte code itself: the
//! opcodes of protocols 0–5 build plain [`Value`]s, numpy arrays and scalars are decoded from their
//! dtype, shape and bytes, and a class becomes an [`Object`] holding its name, arguments and state
//! (the `__dict__` a dataclass pickles). Only the classes the caller names, numpy's array and
//! scalar constructors (both the `numpy.core` and the `numpy._core` paths) and a few builtins may
//! appear; any other global is refused with its full name. Nothing is called, imported or trusted.
//!
//! Every size comes from the input, so every size is checked before it is used: a length prefix
//! against the bytes left, an array's bytes against dtype × shape, the stack and memo against
//! fixed bounds, and the tree that the memo's shared references expand into against a budget (a
//! pickle that refers to one list a million times cannot blow up into memory).

use std::collections::HashMap;
use std::fmt;
use std::ops::Range;

/// A decoded pickle value.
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
    /// Insertion order kept; keys are any hashable value.
    Dict(Vec<(Value, Value)>),
    Set(Vec<Value>),
    Array(NdArray),
    Object(Object),
}

/// An instance of an allowed class: `module.Name`, the constructor arguments and the state that
/// `BUILD` gave it (a dataclass: the dict of its fields).
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub class: String,
    pub args: Vec<Value>,
    pub state: Option<Box<Value>>,
}

/// The element types ropa decodes: booleans, integers and IEEE floats of the usual widths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Bool,
    Int,
    Uint,
    Float,
}

/// A numpy array element type: kind, size in bytes and byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dtype {
    pub kind: Kind,
    pub size: usize,
    pub little_endian: bool,
}

/// A numpy array: its element type, shape and raw bytes in C order (Fortran-ordered input is
/// reordered when read).
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
    /// Where `data` lies in the pickle, byte for byte, when it does (C order, written as bytes):
    /// such an array can be given new values in place with [`patch`], the rest of the file
    /// unchanged.
    pub source: Option<Range<usize>>,
}

impl NdArray {
    /// A little-endian float64 array (numpy's default `<f8`) of `shape`, C order.
    pub fn f8(shape: Vec<usize>, values: &[f64]) -> NdArray {
        NdArray {
            dtype: Dtype {
                kind: Kind::Float,
                size: 8,
                little_endian: true,
            },
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            source: None,
        }
    }
}

/// Why a pickle was refused: the byte offset of the opcode and what was wrong there.
#[derive(Debug, Clone, PartialEq)]
pub struct PickleError {
    pub offset: usize,
    pub message: String,
}

impl fmt::Display for PickleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "pickle byte {}: {}", self.offset, self.message)
    }
}

impl std::error::Error for PickleError {}

/// Bounds on what one pickle may build.
const MAX_STACK: usize = 100_000;
const MAX_MEMO: usize = 10_000_000;
const MAX_NODES: usize = 20_000_000;
/// The expanded tree counts every shared reference again: at most this many values, and at most
/// twice the input's bytes (plus 64 MiB) of strings, bytes and array data.
const MAX_TREE_VALUES: usize = 4_000_000;
const TREE_BYTES_SLACK: usize = 64 << 20;
const MAX_TREE_DEPTH: usize = 200;
/// An array's dimensions.
const MAX_NDIM: usize = 32;

impl Dtype {
    /// numpy's type code (`f8`, `<i4`, `?`, `u1`, `b1` …); `None` for anything else (objects,
    /// strings, structured types, complex numbers).
    fn from_code(code: &str) -> Option<Dtype> {
        let (order, rest) = match code.chars().next()? {
            c @ ('<' | '>' | '=' | '|') => (Some(c), &code[1..]),
            _ => (None, code),
        };
        let (kind, size) = match rest {
            "?" | "b1" => (Kind::Bool, 1),
            _ => {
                let kind = match rest.chars().next()? {
                    'f' => Kind::Float,
                    'i' => Kind::Int,
                    'u' => Kind::Uint,
                    _ => return None,
                };
                let size: usize = rest[1..].parse().ok()?;
                let ok = match kind {
                    Kind::Float => matches!(size, 2 | 4 | 8),
                    _ => matches!(size, 1 | 2 | 4 | 8),
                };
                if !ok {
                    return None;
                }
                (kind, size)
            }
        };
        Some(Dtype {
            kind,
            size,
            little_endian: order != Some('>'),
        })
    }

    /// The Python name of the type (`float64`, `uint8`, `bool`).
    pub fn name(&self) -> String {
        match self.kind {
            Kind::Bool => "bool".into(),
            Kind::Int => format!("int{}", self.size * 8),
            Kind::Uint => format!("uint{}", self.size * 8),
            Kind::Float => format!("float{}", self.size * 8),
        }
    }

    /// One element from its bytes, as f64 (64-bit integers beyond 2^53 lose precision).
    fn read(&self, b: &[u8]) -> f64 {
        let mut buf = [0u8; 8];
        buf[..self.size].copy_from_slice(&b[..self.size]);
        if !self.little_endian {
            buf[..self.size].reverse();
        }
        match (self.kind, self.size) {
            (Kind::Bool, _) => f64::from(u8::from(buf[0] != 0)),
            (Kind::Float, 2) => half_to_f64(u16::from_le_bytes([buf[0], buf[1]])),
            (Kind::Float, 4) => f64::from(f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]])),
            (Kind::Float, _) => f64::from_le_bytes(buf),
            (Kind::Int, n) => {
                let shift = 64 - 8 * n as u32;
                ((i64::from_le_bytes(buf) << shift) >> shift) as f64
            }
            (Kind::Uint, _) => u64::from_le_bytes(buf) as f64,
        }
    }
}

fn half_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f64::from(h & 0x3ff);
    match exp {
        0 => sign * frac * 2f64.powi(-24),
        31 if frac == 0.0 => sign * f64::INFINITY,
        31 => f64::NAN,
        e => sign * (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

impl NdArray {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every element as f64, in C order.
    pub fn to_f64(&self) -> Vec<f64> {
        self.data
            .chunks_exact(self.dtype.size)
            .map(|b| self.dtype.read(b))
            .collect()
    }
}

impl Value {
    /// What the value is, for error messages.
    pub fn kind(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Str(_) => "str".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::List(_) => "list".into(),
            Value::Tuple(_) => "tuple".into(),
            Value::Dict(_) => "dict".into(),
            Value::Set(_) => "set".into(),
            Value::Array(a) => format!("{} array of shape {:?}", a.dtype.name(), a.shape),
            Value::Object(o) => o.class.clone(),
        }
    }

    /// A number: int, float, bool, or an array of one element.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            Value::Bool(b) => Some(f64::from(u8::from(*b))),
            Value::Array(a) if a.len() == 1 => a.to_f64().first().copied(),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// The items of a list or tuple.
    pub fn as_seq(&self) -> Option<&[Value]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_array(&self) -> Option<&NdArray> {
        match self {
            Value::Array(a) => Some(a),
            _ => None,
        }
    }

    /// The value under a string key: of a dict, or of an object's state dict (its attributes).
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .find(|(k, _)| k.as_str() == Some(key))
                .map(|(_, v)| v),
            Value::Object(o) => o.state.as_deref().and_then(|s| s.get(key)),
            _ => None,
        }
    }

    /// The value under a string key, to change it (see [`Value::get`]).
    pub fn get_mut(&mut self, key: &str) -> Option<&mut Value> {
        match self {
            Value::Dict(items) => items
                .iter_mut()
                .find(|(k, _)| k.as_str() == Some(key))
                .map(|(_, v)| v),
            Value::Object(o) => o.state.as_deref_mut().and_then(|s| s.get_mut(key)),
            _ => None,
        }
    }

    /// Every array under this value, in order (shared references once per reference).
    pub fn arrays(&self) -> Vec<&NdArray> {
        let mut out = Vec::new();
        let mut todo = vec![self];
        while let Some(v) = todo.pop() {
            match v {
                Value::Array(a) => out.push(a),
                Value::List(items) | Value::Tuple(items) | Value::Set(items) => {
                    todo.extend(items.iter().rev())
                }
                Value::Dict(items) => {
                    for (k, v) in items.iter().rev() {
                        todo.push(v);
                        todo.push(k);
                    }
                }
                Value::Object(o) => {
                    if let Some(s) = &o.state {
                        todo.push(s);
                    }
                    todo.extend(o.args.iter().rev());
                }
                _ => {}
            }
        }
        out
    }

    /// The class name of an object (`module.Name`).
    pub fn class(&self) -> Option<&str> {
        match self {
            Value::Object(o) => Some(&o.class),
            _ => None,
        }
    }
}

/// The globals a pickle may name, after the caller's class list was applied.
#[derive(Debug, Clone, PartialEq)]
enum Global {
    /// An allowed class (`module.Name`).
    Class(String),
    /// `numpy.core.multiarray._reconstruct` (protocols ≤ 4 arrays).
    Reconstruct,
    /// `numpy.core.numeric._frombuffer` (protocol 5 arrays).
    FromBuffer,
    /// `numpy.ndarray`, only as `_reconstruct`'s first argument.
    Ndarray,
    /// `numpy.dtype`.
    Dtype,
    /// `numpy.core.multiarray.scalar`.
    Scalar,
    /// `copyreg._reconstructor` (protocol 0/1 instances).
    CopyregReconstructor,
    /// `builtins.object`, only as `_reconstructor`'s base.
    Object,
    Set,
    FrozenSet,
    Bytearray,
    /// `_codecs.encode` (protocol 2 bytes).
    CodecsEncode,
    OrderedDict,
}

/// The arena form of a value while the machine runs: containers refer to other nodes by index
/// (the memo shares them), leaves are plain values.
#[derive(Debug, Clone)]
enum Node {
    /// None, bool, int, float, str or bytes.
    Leaf(Value),
    List(Vec<usize>),
    Tuple(Vec<usize>),
    Dict(Vec<(usize, usize)>),
    Set(Vec<usize>),
    Global(Global),
    Dtype(Dtype),
    /// `_reconstruct`'s empty array, waiting for its `BUILD`.
    PendingArray,
    Array(NdArray),
    Object {
        class: String,
        args: Vec<usize>,
        state: Option<usize>,
    },
}

#[derive(Debug, Clone, Copy)]
enum Slot {
    Mark,
    Node(usize),
}

/// Reads one pickle. `classes` lists the `module.Name` of every class the pickle may instantiate
/// (besides numpy arrays and scalars and plain builtins).
pub fn load(bytes: &[u8], classes: &[&str]) -> Result<Value, PickleError> {
    let mut m = Machine {
        input: bytes,
        pos: 0,
        op_at: 0,
        classes,
        nodes: Vec::new(),
        stack: Vec::new(),
        memo: HashMap::new(),
        sources: HashMap::new(),
    };
    let root = m.run()?;
    let mut budget = Budget {
        values: MAX_TREE_VALUES,
        bytes: bytes
            .len()
            .saturating_mul(2)
            .saturating_add(TREE_BYTES_SLACK),
    };
    m.tree(root, 0, &mut budget)
}

/// What the expanded tree may still take.
struct Budget {
    values: usize,
    bytes: usize,
}

struct Machine<'a> {
    input: &'a [u8],
    pos: usize,
    /// Where the current opcode began (for errors).
    op_at: usize,
    classes: &'a [&'a str],
    nodes: Vec<Node>,
    stack: Vec<Slot>,
    memo: HashMap<u64, usize>,
    /// Where each bytes node's contents lie in the input (bytes taken from it as they are).
    sources: HashMap<usize, Range<usize>>,
}

impl Machine<'_> {
    fn err<T>(&self, message: impl Into<String>) -> Result<T, PickleError> {
        Err(PickleError {
            offset: self.op_at,
            message: message.into(),
        })
    }

    fn take(&mut self, n: usize) -> Result<&[u8], PickleError> {
        let left = self.input.len() - self.pos;
        if n > left {
            return self.err(format!(
                "truncated: needs {n} bytes, {left} left in the file"
            ));
        }
        let s = &self.input[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn le(&mut self, n: usize) -> Result<u64, PickleError> {
        let b = self.take(n)?;
        let mut buf = [0u8; 8];
        buf[..n].copy_from_slice(b);
        Ok(u64::from_le_bytes(buf))
    }

    fn len_prefix(&mut self, n: usize) -> Result<usize, PickleError> {
        let v = self.le(n)?;
        usize::try_from(v).or_else(|_| self.err(format!("length {v} too large")))
    }

    fn line(&mut self) -> Result<&str, PickleError> {
        let rest = &self.input[self.pos..];
        let Some(end) = rest.iter().position(|&b| b == b'\n') else {
            return self.err("truncated: a text argument has no end of line");
        };
        self.pos += end + 1;
        match std::str::from_utf8(&rest[..end]) {
            Ok(s) => Ok(s.strip_suffix('\r').unwrap_or(s)),
            Err(_) => self.err("a text argument is not UTF-8"),
        }
    }

    fn add(&mut self, node: Node) -> Result<usize, PickleError> {
        if self.nodes.len() >= MAX_NODES {
            return self.err(format!("more than {MAX_NODES} values"));
        }
        self.nodes.push(node);
        Ok(self.nodes.len() - 1)
    }

    fn push(&mut self, node: Node) -> Result<(), PickleError> {
        let id = self.add(node)?;
        self.push_id(id)
    }

    fn push_id(&mut self, id: usize) -> Result<(), PickleError> {
        if self.stack.len() >= MAX_STACK {
            return self.err(format!("stack deeper than {MAX_STACK}"));
        }
        self.stack.push(Slot::Node(id));
        Ok(())
    }

    fn pop(&mut self) -> Result<usize, PickleError> {
        match self.stack.pop() {
            Some(Slot::Node(id)) => Ok(id),
            Some(Slot::Mark) => self.err("a value was expected, the stack holds a mark"),
            None => self.err("the stack is empty"),
        }
    }

    fn top(&self) -> Result<usize, PickleError> {
        match self.stack.last() {
            Some(Slot::Node(id)) => Ok(*id),
            _ => self.err("a value was expected on the stack"),
        }
    }

    /// Everything above the topmost mark, which is removed.
    fn pop_mark(&mut self) -> Result<Vec<usize>, PickleError> {
        let Some(at) = self.stack.iter().rposition(|s| matches!(s, Slot::Mark)) else {
            return self.err("no mark on the stack");
        };
        // above the topmost mark there are only values
        let items = self.stack[at + 1..]
            .iter()
            .filter_map(|s| match s {
                Slot::Node(id) => Some(*id),
                Slot::Mark => None,
            })
            .collect();
        self.stack.truncate(at);
        Ok(items)
    }

    /// The memo index a PUT/GET opcode names (text, one byte, four bytes), or MEMOIZE's next one.
    fn memo_index(&mut self, op: u8) -> Result<u64, PickleError> {
        match op {
            b'p' | b'g' => {
                let text = self.line()?.to_string();
                text.parse::<u64>()
                    .or_else(|_| self.err(format!("memo index `{text}` is not a number")))
            }
            b'q' | b'h' => Ok(u64::from(self.u8()?)),
            b'r' | b'j' => self.le(4),
            _ => Ok(self.memo.len() as u64),
        }
    }

    fn memo_put(&mut self, key: u64) -> Result<(), PickleError> {
        let id = self.top()?;
        if self.memo.len() >= MAX_MEMO && !self.memo.contains_key(&key) {
            return self.err(format!("more than {MAX_MEMO} memo entries"));
        }
        self.memo.insert(key, id);
        Ok(())
    }

    fn memo_get(&mut self, key: u64) -> Result<(), PickleError> {
        match self.memo.get(&key) {
            Some(&id) => self.push_id(id),
            None => self.err(format!("memo entry {key} was never stored")),
        }
    }

    fn str_of(&self, id: usize) -> Option<&str> {
        match &self.nodes[id] {
            Node::Leaf(Value::Str(s)) => Some(s),
            _ => None,
        }
    }

    fn kind_of(&self, id: usize) -> &'static str {
        match &self.nodes[id] {
            Node::Leaf(Value::None) => "None",
            Node::Leaf(Value::Bool(_)) => "bool",
            Node::Leaf(Value::Int(_)) => "int",
            Node::Leaf(Value::Float(_)) => "float",
            Node::Leaf(Value::Str(_)) => "str",
            Node::Leaf(_) => "bytes",
            Node::List(_) => "list",
            Node::Tuple(_) => "tuple",
            Node::Dict(_) => "dict",
            Node::Set(_) => "set",
            Node::Global(_) => "global",
            Node::Dtype(_) => "dtype",
            Node::PendingArray | Node::Array(_) => "array",
            Node::Object { .. } => "object",
        }
    }

    fn tuple_items(&self, id: usize, what: &str) -> Result<Vec<usize>, PickleError> {
        match &self.nodes[id] {
            Node::Tuple(v) | Node::List(v) => Ok(v.clone()),
            _ => self.err(format!("{what} must be a tuple, not {}", self.kind_of(id))),
        }
    }

    fn global(&self, module: &str, name: &str) -> Result<Global, PickleError> {
        let numpy = |m: &str, inner: &str| {
            m == format!("numpy.core.{inner}") || m == format!("numpy._core.{inner}")
        };
        let g = match (module, name) {
            (m, "_reconstruct") if numpy(m, "multiarray") => Global::Reconstruct,
            (m, "scalar") if numpy(m, "multiarray") => Global::Scalar,
            (m, "_frombuffer") if numpy(m, "numeric") => Global::FromBuffer,
            ("numpy", "ndarray") => Global::Ndarray,
            ("numpy", "dtype") => Global::Dtype,
            ("copyreg" | "copy_reg", "_reconstructor") => Global::CopyregReconstructor,
            ("builtins" | "__builtin__", "object") => Global::Object,
            ("builtins" | "__builtin__", "set") => Global::Set,
            ("builtins" | "__builtin__", "frozenset") => Global::FrozenSet,
            ("builtins" | "__builtin__", "bytearray") => Global::Bytearray,
            ("_codecs", "encode") => Global::CodecsEncode,
            ("collections", "OrderedDict") => Global::OrderedDict,
            _ => {
                let full = format!("{module}.{name}");
                if self.classes.contains(&full.as_str()) {
                    Global::Class(full)
                } else {
                    return self.err(format!(
                        "refused: the pickle names `{full}`, which is not one of the classes \
                         ropa reads here"
                    ));
                }
            }
        };
        Ok(g)
    }

    fn run(&mut self) -> Result<usize, PickleError> {
        loop {
            self.op_at = self.pos;
            let op = match self.take(1) {
                Ok(b) => b[0],
                Err(_) => return self.err("truncated: the pickle ends before its STOP opcode"),
            };
            match op {
                b'.' => {
                    let root = self.pop()?;
                    return Ok(root);
                }
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return self.err(format!("protocol {proto} is newer than 5"));
                    }
                }
                0x95 => {
                    self.le(8)?; // FRAME: a length hint only
                }
                b'(' => {
                    if self.stack.len() >= MAX_STACK {
                        return self.err(format!("stack deeper than {MAX_STACK}"));
                    }
                    self.stack.push(Slot::Mark);
                }
                b'0' => {
                    self.stack
                        .pop()
                        .map_or_else(|| self.err("the stack is empty"), |_| Ok(()))?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let id = self.top()?;
                    self.push_id(id)?;
                }
                b'N' => self.push(Node::Leaf(Value::None))?,
                0x88 => self.push(Node::Leaf(Value::Bool(true)))?,
                0x89 => self.push(Node::Leaf(Value::Bool(false)))?,
                b'J' => {
                    let v = self.le(4)? as u32 as i32;
                    self.push(Node::Leaf(Value::Int(i64::from(v))))?;
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Node::Leaf(Value::Int(i64::from(v))))?;
                }
                b'M' => {
                    let v = self.le(2)?;
                    self.push(Node::Leaf(Value::Int(v as i64)))?;
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        usize::from(self.u8()?)
                    } else {
                        self.len_prefix(4)?
                    };
                    let b = self.take(n)?.to_vec();
                    let v = long_from_le(&b).map_or_else(
                        || self.err(format!("an integer of {n} bytes does not fit 64 bits")),
                        Ok,
                    )?;
                    self.push(Node::Leaf(Value::Int(v)))?;
                }
                b'I' => {
                    let text = self.line()?.to_string();
                    let node = match text.as_str() {
                        "00" => Node::Leaf(Value::Bool(false)),
                        "01" => Node::Leaf(Value::Bool(true)),
                        t => match t.parse::<i64>() {
                            Ok(v) => Node::Leaf(Value::Int(v)),
                            Err(_) => return self.err(format!("INT `{t}` is not an integer")),
                        },
                    };
                    self.push(node)?;
                }
                b'L' => {
                    let text = self.line()?.to_string();
                    match text.trim_end_matches('L').parse::<i64>() {
                        Ok(v) => self.push(Node::Leaf(Value::Int(v)))?,
                        Err(_) => return self.err(format!("LONG `{text}` does not fit 64 bits")),
                    }
                }
                b'F' => {
                    let text = self.line()?.to_string();
                    match text.parse::<f64>() {
                        Ok(v) => self.push(Node::Leaf(Value::Float(v)))?,
                        Err(_) => return self.err(format!("FLOAT `{text}` is not a number")),
                    }
                }
                b'G' => {
                    let b = self.take(8)?;
                    let v = f64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
                    self.push(Node::Leaf(Value::Float(v)))?;
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.len_prefix(4)?,
                        0x8c => usize::from(self.u8()?),
                        _ => self.len_prefix(8)?,
                    };
                    let b = self.take(n)?;
                    let s = match std::str::from_utf8(b) {
                        Ok(s) => s.to_string(),
                        Err(_) => return self.err("a string is not UTF-8"),
                    };
                    self.push(Node::Leaf(Value::Str(s)))?;
                }
                b'V' => {
                    let s = self.line()?.to_string();
                    if s.contains('\\') {
                        return self.err("protocol-0 UNICODE with escapes is not read");
                    }
                    self.push(Node::Leaf(Value::Str(s)))?;
                }
                b'B' | b'C' | 0x8e | 0x96 | b'T' | b'U' => {
                    let n = match op {
                        b'C' | b'U' => usize::from(self.u8()?),
                        b'B' | b'T' => self.len_prefix(4)?,
                        _ => self.len_prefix(8)?,
                    };
                    let start = self.pos;
                    let b = self.take(n)?.to_vec();
                    self.push(Node::Leaf(Value::Bytes(b)))?;
                    self.sources.insert(self.nodes.len() - 1, start..start + n);
                }
                b']' => self.push(Node::List(Vec::new()))?,
                b')' => self.push(Node::Tuple(Vec::new()))?,
                b'}' => self.push(Node::Dict(Vec::new()))?,
                0x8f => self.push(Node::Set(Vec::new()))?,
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Node::List(items))?;
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Node::Tuple(items))?;
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    self.push(Node::Set(items))?;
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Node::Tuple(items))?;
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let pairs = self.pairs(&items)?;
                    self.push(Node::Dict(pairs))?;
                }
                b'a' => {
                    let v = self.pop()?;
                    self.extend(&[v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.extend(&items)?;
                }
                0x90 => {
                    let items = self.pop_mark()?;
                    let target = self.top()?;
                    match &mut self.nodes[target] {
                        Node::Set(v) => v.extend(items),
                        _ => return self.err("ADDITEMS on something that is not a set"),
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(&[(k, v)])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let pairs = self.pairs(&items)?;
                    self.set_items(&pairs)?;
                }
                b'p' | b'q' | b'r' | 0x94 => {
                    let k = self.memo_index(op)?;
                    self.memo_put(k)?;
                }
                b'g' | b'h' | b'j' => {
                    let k = self.memo_index(op)?;
                    self.memo_get(k)?;
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    let g = self.global(&module, &name)?;
                    self.push(Node::Global(g))?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Some(module), Some(name)) = (self.str_of(module), self.str_of(name))
                    else {
                        return self.err("STACK_GLOBAL needs two strings");
                    };
                    let g = self.global(module, name)?;
                    self.push(Node::Global(g))?;
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let node = self.reduce(callable, args)?;
                    self.push(node)?;
                }
                0x81 => {
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let node = self.reduce(cls, args)?;
                    self.push(node)?;
                }
                0x92 => {
                    let kwargs = self.pop()?;
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    if !matches!(&self.nodes[kwargs], Node::Dict(d) if d.is_empty()) {
                        return self.err("NEWOBJ_EX with keyword arguments is not read");
                    }
                    let node = self.reduce(cls, args)?;
                    self.push(node)?;
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?;
                    self.build(target, state)?;
                }
                b'P' | b'Q' => return self.err("refused: persistent ids are not read"),
                0x82..=0x84 => return self.err("refused: extension-registry codes are not read"),
                0x97 | 0x98 => return self.err("refused: out-of-band buffers are not read"),
                b'i' | b'o' => {
                    return self.err("refused: protocol-0/1 INST and OBJ opcodes are not read")
                }
                b'S' => return self.err("protocol-0 STRING is not read"),
                other => return self.err(format!("unknown opcode 0x{other:02x}")),
            }
        }
    }

    fn pairs(&self, items: &[usize]) -> Result<Vec<(usize, usize)>, PickleError> {
        if !items.len().is_multiple_of(2) {
            return self.err("a dict needs key/value pairs, found an odd count");
        }
        Ok(items.chunks_exact(2).map(|p| (p[0], p[1])).collect())
    }

    fn extend(&mut self, items: &[usize]) -> Result<(), PickleError> {
        let target = self.top()?;
        match &mut self.nodes[target] {
            Node::List(v) => {
                v.extend_from_slice(items);
                Ok(())
            }
            _ => self.err(format!("APPEND on a {}", self.kind_of(target))),
        }
    }

    fn set_items(&mut self, pairs: &[(usize, usize)]) -> Result<(), PickleError> {
        let target = self.top()?;
        match &mut self.nodes[target] {
            Node::Dict(v) => {
                v.extend_from_slice(pairs);
                Ok(())
            }
            _ => self.err(format!("SETITEM on a {}", self.kind_of(target))),
        }
    }

    fn dtype_of(&self, id: usize) -> Result<Dtype, PickleError> {
        match &self.nodes[id] {
            Node::Dtype(d) => Ok(*d),
            _ => self.err(format!("a dtype was expected, not {}", self.kind_of(id))),
        }
    }

    fn bytes_of(&self, id: usize, what: &str) -> Result<Vec<u8>, PickleError> {
        match &self.nodes[id] {
            Node::Leaf(Value::Bytes(b)) => Ok(b.clone()),
            // protocol 0/1 arrays keep their bytes as a latin-1 string
            Node::Leaf(Value::Str(s)) => s
                .chars()
                .map(|c| u8::try_from(u32::from(c)).ok())
                .collect::<Option<Vec<u8>>>()
                .map_or_else(
                    || self.err(format!("{what}: a string that is not latin-1 bytes")),
                    Ok,
                ),
            _ => self.err(format!("{what} must be bytes, not {}", self.kind_of(id))),
        }
    }

    fn shape_of(&self, id: usize) -> Result<Vec<usize>, PickleError> {
        let items = self.tuple_items(id, "an array's shape")?;
        if items.len() > MAX_NDIM {
            return self.err(format!("an array of {} dimensions", items.len()));
        }
        items
            .iter()
            .map(|&d| match self.nodes[d] {
                Node::Leaf(Value::Int(n)) if n >= 0 => Ok(n as usize),
                _ => self.err("an array dimension is not a non-negative integer"),
            })
            .collect()
    }

    /// An array from dtype, shape and the bytes node `data_id`, its size checked and Fortran order
    /// made C order; its source range kept when its bytes lie in the input as they are.
    fn array(
        &self,
        dtype: Dtype,
        shape: Vec<usize>,
        data_id: usize,
        fortran: bool,
    ) -> Result<Node, PickleError> {
        let data = self.bytes_of(data_id, "an array's data")?;
        let count = shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .and_then(|n| n.checked_mul(dtype.size));
        if count != Some(data.len()) {
            return self.err(format!(
                "a {} array of shape {shape:?} needs {} bytes, the pickle holds {}",
                dtype.name(),
                count.map_or("too many".to_string(), |n| n.to_string()),
                data.len()
            ));
        }
        let reordered = fortran && shape.len() > 1;
        let source = match reordered {
            true => None,
            false => self.sources.get(&data_id).cloned(),
        };
        let data = match reordered {
            true => fortran_to_c(&data, &shape, dtype.size),
            false => data,
        };
        Ok(Node::Array(NdArray {
            dtype,
            shape,
            data,
            source,
        }))
    }

    fn reduce(&mut self, callable: usize, args: usize) -> Result<Node, PickleError> {
        let Node::Global(g) = self.nodes[callable].clone() else {
            return self.err(format!(
                "refused: a {} is called, only named globals may be",
                self.kind_of(callable)
            ));
        };
        let a = self.tuple_items(args, "the arguments")?;
        let arg = |i: usize| a.get(i).copied();
        match g {
            Global::Class(class) => Ok(Node::Object {
                class,
                args: a,
                state: None,
            }),
            Global::Reconstruct => match arg(0).map(|i| &self.nodes[i]) {
                Some(Node::Global(Global::Ndarray)) => Ok(Node::PendingArray),
                _ => self.err("numpy _reconstruct of something that is not numpy.ndarray"),
            },
            Global::FromBuffer => {
                let (Some(buf), Some(dt), Some(shape)) = (arg(0), arg(1), arg(2)) else {
                    return self.err("numpy _frombuffer needs (buffer, dtype, shape, order)");
                };
                let fortran = arg(3).and_then(|o| self.str_of(o)) == Some("F");
                let (dtype, shape) = (self.dtype_of(dt)?, self.shape_of(shape)?);
                self.array(dtype, shape, buf, fortran)
            }
            Global::Dtype => {
                let code = arg(0).and_then(|c| self.str_of(c)).unwrap_or("");
                match Dtype::from_code(code) {
                    Some(d) => Ok(Node::Dtype(d)),
                    None => self.err(format!(
                        "refused: numpy dtype `{code}` (ropa reads bool, int, uint and float)"
                    )),
                }
            }
            Global::Scalar => {
                let (Some(dt), Some(b)) = (arg(0), arg(1)) else {
                    return self.err("numpy scalar needs (dtype, bytes)");
                };
                let dtype = self.dtype_of(dt)?;
                let b = self.bytes_of(b, "a numpy scalar")?;
                if b.len() != dtype.size {
                    return self.err(format!("a {} scalar of {} bytes", dtype.name(), b.len()));
                }
                let v = dtype.read(&b);
                Ok(match dtype.kind {
                    Kind::Bool => Node::Leaf(Value::Bool(v != 0.0)),
                    Kind::Float => Node::Leaf(Value::Float(v)),
                    Kind::Int | Kind::Uint => Node::Leaf(Value::Int(v as i64)),
                })
            }
            Global::CopyregReconstructor => {
                let (Some(cls), Some(base)) = (arg(0), arg(1)) else {
                    return self.err("copyreg _reconstructor needs (class, base, state)");
                };
                let Node::Global(Global::Class(class)) = self.nodes[cls].clone() else {
                    return self.err("copyreg _reconstructor of something that is not a class");
                };
                if !matches!(self.nodes[base], Node::Global(Global::Object)) {
                    return self.err(format!(
                        "`{class}` is rebuilt from a base other than object"
                    ));
                }
                let state = arg(2).filter(|&s| !matches!(self.nodes[s], Node::Leaf(Value::None)));
                Ok(Node::Object {
                    class,
                    args: Vec::new(),
                    state,
                })
            }
            Global::Set | Global::FrozenSet => match arg(0) {
                None => Ok(Node::Set(Vec::new())),
                Some(items) => Ok(Node::Set(self.tuple_items(items, "a set's items")?)),
            },
            Global::Bytearray => match arg(0) {
                None => Ok(Node::Leaf(Value::Bytes(Vec::new()))),
                Some(b) => Ok(Node::Leaf(Value::Bytes(self.bytes_of(b, "a bytearray")?))),
            },
            Global::CodecsEncode => {
                let text = arg(0).and_then(|t| self.str_of(t));
                let codec = arg(1).and_then(|c| self.str_of(c));
                match (text, codec) {
                    (Some(_), Some("latin1" | "latin-1")) => {
                        let b = self.bytes_of(a[0], "_codecs.encode")?;
                        Ok(Node::Leaf(Value::Bytes(b)))
                    }
                    _ => self.err("_codecs.encode other than of a string in latin1"),
                }
            }
            Global::OrderedDict => Ok(Node::Dict(Vec::new())),
            Global::Ndarray | Global::Object => self.err("numpy.ndarray or object called directly"),
        }
    }

    fn build(&mut self, target: usize, state: usize) -> Result<(), PickleError> {
        match self.nodes[target].clone() {
            Node::PendingArray => {
                let s = self.tuple_items(state, "an array's state")?;
                // (version, shape, dtype, is_fortran, data); the version is left out by old numpy
                let s = if s.len() == 5 { &s[1..] } else { &s[..] };
                let [shape, dtype, fortran, data] = s else {
                    return self.err("an array's state is not (shape, dtype, is_fortran, data)");
                };
                let shape = self.shape_of(*shape)?;
                let dtype = self.dtype_of(*dtype)?;
                let fortran = matches!(
                    self.nodes[*fortran],
                    Node::Leaf(Value::Bool(true)) | Node::Leaf(Value::Int(1))
                );
                if matches!(self.nodes[*data], Node::List(_)) {
                    return self.err("refused: an array of Python objects");
                }
                self.nodes[target] = self.array(dtype, shape, *data, fortran)?;
                Ok(())
            }
            Node::Dtype(mut d) => {
                // (version, byte order, subarray, names, fields, elsize, alignment, flags)
                let s = self.tuple_items(state, "a dtype's state")?;
                if s.len() < 2 {
                    return self.err("a dtype's state is too short");
                }
                if let Some(&names) = s.get(3) {
                    if !matches!(self.nodes[names], Node::Leaf(Value::None)) {
                        return self.err("refused: a structured numpy dtype");
                    }
                }
                match self.str_of(s[1]) {
                    Some("<") | Some("|") | Some("=") => d.little_endian = true,
                    Some(">") => d.little_endian = false,
                    _ => return self.err("a dtype's byte order is not one of < > | ="),
                }
                self.nodes[target] = Node::Dtype(d);
                Ok(())
            }
            Node::Object { class, args, .. } => {
                // a dict, or (dict | None, slots dict) for classes with __slots__
                let state = match &self.nodes[state] {
                    Node::Tuple(t) if t.len() == 2 => {
                        let (d, slots) = (t[0], t[1]);
                        let mut merged = match &self.nodes[d] {
                            Node::Dict(p) => p.clone(),
                            _ => Vec::new(),
                        };
                        if let Node::Dict(p) = &self.nodes[slots] {
                            merged.extend_from_slice(p);
                        }
                        self.add(Node::Dict(merged))?
                    }
                    _ => state,
                };
                self.nodes[target] = Node::Object {
                    class,
                    args,
                    state: Some(state),
                };
                Ok(())
            }
            _ => self.err(format!("BUILD on a {}", self.kind_of(target))),
        }
    }

    /// The value tree under `id`; shared references are expanded, within the budget.
    fn tree(&self, id: usize, depth: usize, budget: &mut Budget) -> Result<Value, PickleError> {
        if depth > MAX_TREE_DEPTH {
            return Err(PickleError {
                offset: self.input.len(),
                message: format!("nested deeper than {MAX_TREE_DEPTH} (or a cycle)"),
            });
        }
        let bytes = match &self.nodes[id] {
            Node::Leaf(Value::Str(s)) => s.len(),
            Node::Leaf(Value::Bytes(b)) => b.len(),
            Node::Array(a) => a.data.len(),
            _ => 0,
        };
        if budget.values == 0 || bytes > budget.bytes {
            return Err(PickleError {
                offset: self.input.len(),
                message: format!(
                    "its shared references expand beyond {MAX_TREE_VALUES} values or twice \
                     the file's bytes"
                ),
            });
        }
        budget.values -= 1;
        budget.bytes -= bytes;
        let seq = |items: &[usize], budget: &mut Budget| -> Result<Vec<Value>, PickleError> {
            items
                .iter()
                .map(|&i| self.tree(i, depth + 1, budget))
                .collect()
        };
        Ok(match &self.nodes[id] {
            Node::Leaf(leaf) => leaf.clone(),
            Node::List(v) => Value::List(seq(v, budget)?),
            Node::Tuple(v) => Value::Tuple(seq(v, budget)?),
            Node::Set(v) => Value::Set(seq(v, budget)?),
            Node::Dict(p) => {
                let mut out = Vec::with_capacity(p.len());
                for &(k, v) in p {
                    out.push((
                        self.tree(k, depth + 1, budget)?,
                        self.tree(v, depth + 1, budget)?,
                    ));
                }
                Value::Dict(out)
            }
            Node::Array(a) => Value::Array(a.clone()),
            Node::Object { class, args, state } => Value::Object(Object {
                class: class.clone(),
                args: seq(args, budget)?,
                state: match state {
                    Some(s) => Some(Box::new(self.tree(*s, depth + 1, budget)?)),
                    None => None,
                },
            }),
            Node::Global(g) => {
                return Err(PickleError {
                    offset: self.input.len(),
                    message: format!("a bare global ({g:?}) is left in the value"),
                })
            }
            Node::Dtype(d) => Value::Str(d.name()),
            Node::PendingArray => {
                return Err(PickleError {
                    offset: self.input.len(),
                    message: "a numpy array was never given its data".into(),
                })
            }
        })
    }
}

/// Writes `values` over the bytes of `array` inside `pickle` (the file it was read from), in the
/// array's own element type and byte order: the file stays the same pickle byte for byte but for
/// those values. Floating-point arrays only; the count must match.
pub fn patch(pickle: &mut [u8], array: &NdArray, values: &[f64]) -> Result<(), PickleError> {
    let at = array.source.clone().map_or(0, |r| r.start);
    let fail = |message: String| {
        Err(PickleError {
            offset: at,
            message,
        })
    };
    let Some(range) = array.source.clone() else {
        return fail(
            "the array's bytes are not stored as they are (Fortran order or protocol 0–2 text)"
                .into(),
        );
    };
    if pickle.get(range.clone()) != Some(&array.data[..]) {
        return fail("the array was not read from this file".into());
    }
    if values.len() != array.len() {
        return fail(format!(
            "{} values for an array of {}",
            values.len(),
            array.len()
        ));
    }
    let d = array.dtype;
    if d.kind != Kind::Float || d.size == 2 {
        return fail(format!("a {} array is not patched", d.name()));
    }
    for (chunk, &v) in pickle[range].chunks_exact_mut(d.size).zip(values) {
        match (d.size, d.little_endian) {
            (8, true) => chunk.copy_from_slice(&v.to_le_bytes()),
            (8, false) => chunk.copy_from_slice(&v.to_be_bytes()),
            (_, true) => chunk.copy_from_slice(&(v as f32).to_le_bytes()),
            (_, false) => chunk.copy_from_slice(&(v as f32).to_be_bytes()),
        }
    }
    Ok(())
}

/// A little-endian two's-complement integer of up to 8 bytes.
fn long_from_le(b: &[u8]) -> Option<i64> {
    if b.is_empty() {
        return Some(0);
    }
    let negative = b[b.len() - 1] & 0x80 != 0;
    let fill = if negative { 0xff } else { 0 };
    // bytes past the eighth must only be sign extension
    if b.len() > 8 && b[8..].iter().any(|&x| x != fill) {
        return None;
    }
    let mut buf = [fill; 8];
    let n = b.len().min(8);
    buf[..n].copy_from_slice(&b[..n]);
    let v = i64::from_le_bytes(buf);
    // a 9-byte positive number whose 8th byte has the top bit set does not fit
    if b.len() > 8 && (v < 0) != negative {
        return None;
    }
    Some(v)
}

/// Column-major bytes to row-major.
fn fortran_to_c(data: &[u8], shape: &[usize], size: usize) -> Vec<u8> {
    let n: usize = shape.iter().product();
    let mut out = vec![0u8; data.len()];
    let mut index = vec![0usize; shape.len()];
    for c in 0..n {
        // `index` is the C-order multi-index of element c; its Fortran offset:
        let mut f = 0;
        let mut stride = 1;
        for (i, &d) in index.iter().zip(shape) {
            f += i * stride;
            stride *= d;
        }
        out[c * size..(c + 1) * size].copy_from_slice(&data[f * size..(f + 1) * size]);
        for k in (0..shape.len()).rev() {
            index[k] += 1;
            if index[k] < shape[k] {
                break;
            }
            index[k] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_integers_are_read_in_twos_complement() {
        assert_eq!(long_from_le(&[]), Some(0));
        assert_eq!(long_from_le(&[0xff]), Some(-1));
        assert_eq!(long_from_le(&[0x00, 0x01]), Some(256));
        assert_eq!(long_from_le(&[0xff; 9]), Some(-1));
        assert_eq!(long_from_le(&[0, 0, 0, 0, 0, 0, 0, 0x80, 0]), None);
        assert_eq!(long_from_le(&[1, 0, 0, 0, 0, 0, 0, 0, 1]), None);
    }

    #[test]
    fn fortran_order_becomes_c_order() {
        // [[1, 2, 3], [4, 5, 6]] stored column by column: 1 4 2 5 3 6
        let f = [1u8, 4, 2, 5, 3, 6];
        assert_eq!(fortran_to_c(&f, &[2, 3], 1), vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn half_floats_decode() {
        assert_eq!(half_to_f64(0x3c00), 1.0);
        assert_eq!(half_to_f64(0xc000), -2.0);
        assert_eq!(half_to_f64(0x0001), 2f64.powi(-24));
    }

    #[test]
    fn a_hand_written_protocol_2_pickle_reads() {
        // pickle.dumps({'a': [1, 2.5, None, True]}, protocol=2)
        let p = b"\x80\x02}q\x00X\x01\x00\x00\x00aq\x01]q\x02(K\x01G@\x04\x00\x00\x00\x00\x00\x00N\x88es.";
        let v = load(p, &[]).unwrap();
        let a = v.get("a").unwrap().as_seq().unwrap();
        assert_eq!(
            a,
            &[
                Value::Int(1),
                Value::Float(2.5),
                Value::None,
                Value::Bool(true)
            ]
        );
    }

    #[test]
    fn an_unlisted_global_is_refused_by_name() {
        // pickle.dumps(os.system) at protocol 2: c posix\nsystem
        let p = b"\x80\x02cposix\nsystem\nq\x00.";
        let e = load(p, &[]).unwrap_err();
        assert!(e.message.contains("`posix.system`"), "{e}");
    }

    #[test]
    fn a_memo_bomb_is_bounded() {
        // a list holding the same list twice, nested 40 deep: 2^40 values when expanded
        let mut p = b"\x80\x02]".to_vec();
        for i in 0..40u8 {
            p.extend_from_slice(&[b'q', i, b'h', i, b'h', i, 0x86]);
        }
        p.push(b'.');
        let e = load(&p, &[]).unwrap_err();
        assert!(e.message.contains("expand beyond"), "{e}");
    }

    #[test]
    fn truncated_input_is_an_error_with_an_offset() {
        let p = b"\x80\x02X\xff\x00\x00\x00ab";
        let e = load(p, &[]).unwrap_err();
        assert_eq!(e.offset, 2);
        assert!(e.message.contains("truncated"), "{e}");
        assert!(load(b"\x80\x02N", &[])
            .unwrap_err()
            .message
            .contains("STOP"));
    }
}
