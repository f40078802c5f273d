//! The RTDE wire codec (protocol version 2): package framing, every package both sides
//! send, field types and recipes. Pure bytes in, bytes out — no sockets — so the client,
//! the emulator, the tests and the fuzz target all share one parser.
//!
//! Every package is a big-endian `uint16 size` (header included) + `uint8 type` + payload.
//! The same type byte means different payloads by direction (a 'V' request carries the
//! asked version, a 'V' reply the verdict), hence [`Request`] (client → controller) and
//! [`Reply`] (controller → client). Data packages are decoded against the [`Recipe`] the
//! setup reply announced.

use std::io::Read;

/// Bytes in a package header (`uint16 size` + `uint8 type`).
pub const HEADER_LEN: usize = 3;
/// Largest package the 16-bit size field can describe.
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;
/// Longest text-message field (its length is one byte).
pub const MAX_TEXT_LEN: usize = u8::MAX as usize;
/// The protocol version this codec speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Package type bytes.
pub mod kind {
    /// Request protocol version.
    pub const PROTOCOL_VERSION: u8 = b'V';
    /// Controller (URControl) version.
    pub const CONTROLLER_VERSION: u8 = b'v';
    /// Text message.
    pub const TEXT: u8 = b'M';
    /// Data package.
    pub const DATA: u8 = b'U';
    /// Setup outputs.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// Setup inputs.
    pub const SETUP_INPUTS: u8 = b'I';
    /// Start streaming.
    pub const START: u8 = b'S';
    /// Pause streaming.
    pub const PAUSE: u8 = b'P';
    /// Every known type byte.
    pub const ALL: [u8; 8] =
        [PROTOCOL_VERSION, CONTROLLER_VERSION, TEXT, DATA, SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE];
}

/// Why bytes could not be decoded or a package could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtdeError {
    /// Fewer bytes than the structure needs.
    #[error("{what}: need {needed} bytes, got {got}")]
    Short {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// The header's size field disagrees with the bytes of the package.
    #[error(
        "size field says {declared} bytes but the package has {actual}; allowed: {HEADER_LEN}..={MAX_PACKAGE_LEN} and equal"
    )]
    SizeMismatch {
        /// Value of the size field.
        declared: usize,
        /// Bytes actually present.
        actual: usize,
    },
    /// A type byte this protocol does not define.
    #[error("unknown package type {0:#04x}; allowed: V v M U O I S P")]
    UnknownType(u8),
    /// Bytes left over after a package's last field.
    #[error("package '{package}': {extra} trailing bytes after the last field")]
    Trailing {
        /// Package type character.
        package: char,
        /// Bytes left over.
        extra: usize,
    },
    /// A field type name the protocol does not define.
    #[error(
        "unknown field type `{0}`; allowed: BOOL, UINT8, UINT32, UINT64, INT32, DOUBLE, VECTOR3D, VECTOR6D, VECTOR6INT32, VECTOR6UINT32"
    )]
    UnknownFieldType(String),
    /// Text that is not UTF-8 (the protocol's strings are ASCII).
    #[error("{what} is not valid UTF-8")]
    NotText {
        /// Which string.
        what: &'static str,
    },
    /// Something to encode does not fit its length field.
    #[error("{what} is {len} bytes; allowed: at most {max}")]
    TooLong {
        /// What was too long.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// A value does not match its recipe slot.
    #[error("recipe field {index}: got a {got} value, the recipe says {expected}")]
    ValueType {
        /// Position in the recipe.
        index: usize,
        /// The recipe's type.
        expected: &'static str,
        /// The value's type.
        got: &'static str,
    },
    /// Wrong number of values for a recipe.
    #[error("recipe {recipe} has {expected} fields, got {got} values")]
    FieldCount {
        /// Recipe id.
        recipe: u8,
        /// Fields in the recipe.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A data package for another recipe.
    #[error("data package for recipe {got}, expected recipe {expected}")]
    RecipeId {
        /// Recipe the decoder holds.
        expected: u8,
        /// Recipe id in the package.
        got: u8,
    },
    /// A BOOL field or accepted flag that is neither 0 nor 1.
    #[error("BOOL field holds {0}; allowed: 0 or 1")]
    BadBool(u8),
    /// A setup request or reply without any variable.
    #[error("{0} lists no variables")]
    EmptyRecipe(&'static str),
}

/// The type of one recipe field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    /// One byte, 0 or 1.
    Bool,
    /// `uint8`.
    Uint8,
    /// `uint32`.
    Uint32,
    /// `uint64`.
    Uint64,
    /// `int32`.
    Int32,
    /// IEEE double.
    Double,
    /// 3 doubles.
    Vector3d,
    /// 6 doubles.
    Vector6d,
    /// 6 × `int32`.
    Vector6Int32,
    /// 6 × `uint32`.
    Vector6Uint32,
}

impl FieldType {
    /// Every field type.
    pub const ALL: [FieldType; 10] = [
        FieldType::Bool,
        FieldType::Uint8,
        FieldType::Uint32,
        FieldType::Uint64,
        FieldType::Int32,
        FieldType::Double,
        FieldType::Vector3d,
        FieldType::Vector6d,
        FieldType::Vector6Int32,
        FieldType::Vector6Uint32,
    ];

    /// The name in setup replies.
    pub fn name(self) -> &'static str {
        match self {
            FieldType::Bool => "BOOL",
            FieldType::Uint8 => "UINT8",
            FieldType::Uint32 => "UINT32",
            FieldType::Uint64 => "UINT64",
            FieldType::Int32 => "INT32",
            FieldType::Double => "DOUBLE",
            FieldType::Vector3d => "VECTOR3D",
            FieldType::Vector6d => "VECTOR6D",
            FieldType::Vector6Int32 => "VECTOR6INT32",
            FieldType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Parses a type name.
    pub fn from_name(name: &str) -> Option<FieldType> {
        FieldType::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Encoded size in bytes.
    pub fn size(self) -> usize {
        match self {
            FieldType::Bool | FieldType::Uint8 => 1,
            FieldType::Uint32 | FieldType::Int32 => 4,
            FieldType::Uint64 | FieldType::Double => 8,
            FieldType::Vector3d => 24,
            FieldType::Vector6d => 48,
            FieldType::Vector6Int32 | FieldType::Vector6Uint32 => 24,
        }
    }
}

/// One field value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// BOOL.
    Bool(bool),
    /// UINT8.
    Uint8(u8),
    /// UINT32.
    Uint32(u32),
    /// UINT64.
    Uint64(u64),
    /// INT32.
    Int32(i32),
    /// DOUBLE.
    Double(f64),
    /// VECTOR3D.
    Vector3d([f64; 3]),
    /// VECTOR6D.
    Vector6d([f64; 6]),
    /// VECTOR6INT32.
    Vector6Int32([i32; 6]),
    /// VECTOR6UINT32.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The value's field type.
    pub fn field_type(&self) -> FieldType {
        match self {
            Value::Bool(_) => FieldType::Bool,
            Value::Uint8(_) => FieldType::Uint8,
            Value::Uint32(_) => FieldType::Uint32,
            Value::Uint64(_) => FieldType::Uint64,
            Value::Int32(_) => FieldType::Int32,
            Value::Double(_) => FieldType::Double,
            Value::Vector3d(_) => FieldType::Vector3d,
            Value::Vector6d(_) => FieldType::Vector6d,
            Value::Vector6Int32(_) => FieldType::Vector6Int32,
            Value::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// The zero value of a type.
    pub fn zero(t: FieldType) -> Value {
        match t {
            FieldType::Bool => Value::Bool(false),
            FieldType::Uint8 => Value::Uint8(0),
            FieldType::Uint32 => Value::Uint32(0),
            FieldType::Uint64 => Value::Uint64(0),
            FieldType::Int32 => Value::Int32(0),
            FieldType::Double => Value::Double(0.0),
            FieldType::Vector3d => Value::Vector3d([0.0; 3]),
            FieldType::Vector6d => Value::Vector6d([0.0; 6]),
            FieldType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// As a double (numeric scalars), for convenience on the reading side.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Bool(b) => Some(f64::from(u8::from(b))),
            Value::Uint8(v) => Some(f64::from(v)),
            Value::Uint32(v) => Some(f64::from(v)),
            Value::Uint64(v) => Some(v as f64),
            Value::Int32(v) => Some(f64::from(v)),
            Value::Double(v) => Some(v),
            _ => None,
        }
    }

    /// As a 6-vector of doubles.
    pub fn as_vec6(&self) -> Option<[f64; 6]> {
        match *self {
            Value::Vector6d(v) => Some(v),
            _ => None,
        }
    }

    fn write(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Bool(b) => out.push(u8::from(b)),
            Value::Uint8(v) => out.push(v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    fn read(t: FieldType, r: &mut Cursor<'_>) -> Result<Value, RtdeError> {
        Ok(match t {
            FieldType::Bool => match r.u8("BOOL")? {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                other => return Err(RtdeError::BadBool(other)),
            },
            FieldType::Uint8 => Value::Uint8(r.u8("UINT8")?),
            FieldType::Uint32 => Value::Uint32(r.u32("UINT32")?),
            FieldType::Uint64 => Value::Uint64(u64::from_be_bytes(r.array("UINT64")?)),
            FieldType::Int32 => Value::Int32(i32::from_be_bytes(r.array("INT32")?)),
            FieldType::Double => Value::Double(r.f64("DOUBLE")?),
            FieldType::Vector3d => {
                let mut v = [0.0; 3];
                for x in &mut v {
                    *x = r.f64("VECTOR3D")?;
                }
                Value::Vector3d(v)
            }
            FieldType::Vector6d => {
                let mut v = [0.0; 6];
                for x in &mut v {
                    *x = r.f64("VECTOR6D")?;
                }
                Value::Vector6d(v)
            }
            FieldType::Vector6Int32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = i32::from_be_bytes(r.array("VECTOR6INT32")?);
                }
                Value::Vector6Int32(v)
            }
            FieldType::Vector6Uint32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = r.u32("VECTOR6UINT32")?;
                }
                Value::Vector6Uint32(v)
            }
        })
    }
}

/// A bounds-checked reader over a payload.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Cursor { bytes, pos: 0 }
    }
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], RtdeError> {
        let got = self.bytes.len() - self.pos;
        if got < n {
            return Err(RtdeError::Short { what, needed: n, got });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], RtdeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
    fn u8(&mut self, what: &'static str) -> Result<u8, RtdeError> {
        Ok(self.take(1, what)?[0])
    }
    fn u16(&mut self, what: &'static str) -> Result<u16, RtdeError> {
        Ok(u16::from_be_bytes(self.array(what)?))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, RtdeError> {
        Ok(u32::from_be_bytes(self.array(what)?))
    }
    fn f64(&mut self, what: &'static str) -> Result<f64, RtdeError> {
        Ok(f64::from_be_bytes(self.array(what)?))
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        s
    }
    fn rest_text(&mut self, what: &'static str) -> Result<&'a str, RtdeError> {
        std::str::from_utf8(self.rest()).map_err(|_| RtdeError::NotText { what })
    }
    fn done(&self, package: u8) -> Result<(), RtdeError> {
        let extra = self.bytes.len() - self.pos;
        if extra == 0 { Ok(()) } else { Err(RtdeError::Trailing { package: char::from(package), extra }) }
    }
}

/// A text message ('M'): v2 layout `uint8 len, message, uint8 len, source, uint8 level`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextMessage {
    /// The message.
    pub message: String,
    /// Who sent it.
    pub source: String,
    /// 0 exception, 1 error, 2 warning, 3 info.
    pub level: u8,
}

impl TextMessage {
    /// Message level: exception.
    pub const EXCEPTION: u8 = 0;
    /// Message level: error.
    pub const ERROR: u8 = 1;
    /// Message level: warning.
    pub const WARNING: u8 = 2;
    /// Message level: info.
    pub const INFO: u8 = 3;

    fn write(&self, out: &mut Vec<u8>) -> Result<(), RtdeError> {
        for (what, s) in [("text message", &self.message), ("text message source", &self.source)] {
            if s.len() > MAX_TEXT_LEN {
                return Err(RtdeError::TooLong { what, len: s.len(), max: MAX_TEXT_LEN });
            }
            out.push(s.len() as u8);
            out.extend_from_slice(s.as_bytes());
        }
        out.push(self.level);
        Ok(())
    }

    fn read(r: &mut Cursor<'_>) -> Result<TextMessage, RtdeError> {
        let n = usize::from(r.u8("text message length")?);
        let message = std::str::from_utf8(r.take(n, "text message")?)
            .map_err(|_| RtdeError::NotText { what: "text message" })?
            .to_owned();
        let n = usize::from(r.u8("text source length")?);
        let source = std::str::from_utf8(r.take(n, "text message source")?)
            .map_err(|_| RtdeError::NotText { what: "text message source" })?
            .to_owned();
        let level = r.u8("text message level")?;
        Ok(TextMessage { message, source, level })
    }
}

/// A data package ('U'): the recipe id and the still-encoded fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataPackage {
    /// Recipe id.
    pub recipe_id: u8,
    /// Fields in recipe order, encoded.
    pub fields: Vec<u8>,
}

/// One slot of a setup reply: a type, or why the variable was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// The variable exists and has this type.
    Type(FieldType),
    /// `NOT_FOUND`: no such variable.
    NotFound,
    /// `IN_USE`: another client holds this input.
    InUse,
}

impl Slot {
    fn name(self) -> &'static str {
        match self {
            Slot::Type(t) => t.name(),
            Slot::NotFound => "NOT_FOUND",
            Slot::InUse => "IN_USE",
        }
    }
    fn parse(s: &str) -> Result<Slot, RtdeError> {
        match s {
            "NOT_FOUND" => Ok(Slot::NotFound),
            "IN_USE" => Ok(Slot::InUse),
            _ => FieldType::from_name(s).map(Slot::Type).ok_or_else(|| RtdeError::UnknownFieldType(s.to_owned())),
        }
    }
}

/// A package a client sends to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// 'V': ask for a protocol version.
    ProtocolVersion(u16),
    /// 'v': ask for the controller version.
    ControllerVersion,
    /// 'M': a message for the controller log.
    Text(TextMessage),
    /// 'O': outputs wanted and their rate.
    SetupOutputs {
        /// Output frequency in Hz.
        frequency: f64,
        /// Variable names.
        names: Vec<String>,
    },
    /// 'I': inputs the client will write.
    SetupInputs {
        /// Variable names.
        names: Vec<String>,
    },
    /// 'S': start streaming.
    Start,
    /// 'P': pause streaming.
    Pause,
    /// 'U': input values.
    Data(DataPackage),
}

/// A package the controller sends to a client.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// 'V': whether the asked version is spoken.
    ProtocolVersion {
        /// Accepted.
        accepted: bool,
    },
    /// 'v': controller version.
    ControllerVersion {
        /// Major.
        major: u32,
        /// Minor.
        minor: u32,
        /// Bugfix.
        bugfix: u32,
        /// Build.
        build: u32,
    },
    /// 'M': a message from the controller.
    Text(TextMessage),
    /// 'O': the output recipe.
    SetupOutputs {
        /// Recipe id (0 when refused).
        recipe_id: u8,
        /// One slot per variable asked for.
        slots: Vec<Slot>,
    },
    /// 'I': the input recipe.
    SetupInputs {
        /// Recipe id (0 when refused).
        recipe_id: u8,
        /// One slot per variable asked for.
        slots: Vec<Slot>,
    },
    /// 'S': started.
    Start {
        /// Accepted.
        accepted: bool,
    },
    /// 'P': paused.
    Pause {
        /// Accepted.
        accepted: bool,
    },
    /// 'U': output values.
    Data(DataPackage),
}

fn frame(kind: u8, payload: &[u8]) -> Result<Vec<u8>, RtdeError> {
    let len = HEADER_LEN + payload.len();
    if len > MAX_PACKAGE_LEN {
        return Err(RtdeError::TooLong { what: "package", len, max: MAX_PACKAGE_LEN });
    }
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&(len as u16).to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

/// Splits one complete package (header included) into its type and payload, checking
/// the size field and the type byte.
pub fn split(bytes: &[u8]) -> Result<(u8, &[u8]), RtdeError> {
    if bytes.len() < HEADER_LEN {
        return Err(RtdeError::Short { what: "package header", needed: HEADER_LEN, got: bytes.len() });
    }
    let declared = usize::from(u16::from_be_bytes([bytes[0], bytes[1]]));
    if declared < HEADER_LEN || declared != bytes.len() {
        return Err(RtdeError::SizeMismatch { declared, actual: bytes.len() });
    }
    let kind = bytes[2];
    if !kind::ALL.contains(&kind) {
        return Err(RtdeError::UnknownType(kind));
    }
    Ok((kind, &bytes[HEADER_LEN..]))
}

fn join_names(names: &[String]) -> String {
    names.join(",")
}

fn split_names(text: &str, what: &'static str) -> Result<Vec<String>, RtdeError> {
    if text.is_empty() {
        return Err(RtdeError::EmptyRecipe(what));
    }
    Ok(text.split(',').map(str::to_owned).collect())
}

fn accepted(r: &mut Cursor<'_>, kind: u8) -> Result<bool, RtdeError> {
    let v = match r.u8("accepted flag")? {
        0 => false,
        1 => true,
        other => return Err(RtdeError::BadBool(other)),
    };
    r.done(kind)?;
    Ok(v)
}

impl Request {
    /// The package's type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Request::ProtocolVersion(_) => kind::PROTOCOL_VERSION,
            Request::ControllerVersion => kind::CONTROLLER_VERSION,
            Request::Text(_) => kind::TEXT,
            Request::SetupOutputs { .. } => kind::SETUP_OUTPUTS,
            Request::SetupInputs { .. } => kind::SETUP_INPUTS,
            Request::Start => kind::START,
            Request::Pause => kind::PAUSE,
            Request::Data(_) => kind::DATA,
        }
    }

    /// The complete package (header included).
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        let mut p = Vec::new();
        match self {
            Request::ProtocolVersion(v) => p.extend_from_slice(&v.to_be_bytes()),
            Request::ControllerVersion | Request::Start | Request::Pause => {}
            Request::Text(t) => t.write(&mut p)?,
            Request::SetupOutputs { frequency, names } => {
                if names.is_empty() {
                    return Err(RtdeError::EmptyRecipe("setup outputs"));
                }
                p.extend_from_slice(&frequency.to_be_bytes());
                p.extend_from_slice(join_names(names).as_bytes());
            }
            Request::SetupInputs { names } => {
                if names.is_empty() {
                    return Err(RtdeError::EmptyRecipe("setup inputs"));
                }
                p.extend_from_slice(join_names(names).as_bytes());
            }
            Request::Data(d) => {
                p.push(d.recipe_id);
                p.extend_from_slice(&d.fields);
            }
        }
        frame(self.kind(), &p)
    }

    /// Decodes one complete package a client sent.
    pub fn decode(bytes: &[u8]) -> Result<Request, RtdeError> {
        let (k, payload) = split(bytes)?;
        let mut r = Cursor::new(payload);
        let req = match k {
            kind::PROTOCOL_VERSION => Request::ProtocolVersion(r.u16("protocol version")?),
            kind::CONTROLLER_VERSION => Request::ControllerVersion,
            kind::TEXT => Request::Text(TextMessage::read(&mut r)?),
            kind::SETUP_OUTPUTS => {
                let frequency = r.f64("output frequency")?;
                let names = split_names(r.rest_text("output names")?, "setup outputs")?;
                Request::SetupOutputs { frequency, names }
            }
            kind::SETUP_INPUTS => {
                Request::SetupInputs { names: split_names(r.rest_text("input names")?, "setup inputs")? }
            }
            kind::START => Request::Start,
            kind::PAUSE => Request::Pause,
            kind::DATA => {
                let recipe_id = r.u8("recipe id")?;
                Request::Data(DataPackage { recipe_id, fields: r.rest().to_vec() })
            }
            other => return Err(RtdeError::UnknownType(other)),
        };
        r.done(k)?;
        Ok(req)
    }
}

impl Reply {
    /// The package's type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Reply::ProtocolVersion { .. } => kind::PROTOCOL_VERSION,
            Reply::ControllerVersion { .. } => kind::CONTROLLER_VERSION,
            Reply::Text(_) => kind::TEXT,
            Reply::SetupOutputs { .. } => kind::SETUP_OUTPUTS,
            Reply::SetupInputs { .. } => kind::SETUP_INPUTS,
            Reply::Start { .. } => kind::START,
            Reply::Pause { .. } => kind::PAUSE,
            Reply::Data(_) => kind::DATA,
        }
    }

    /// The complete package (header included).
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        let mut p = Vec::new();
        match self {
            Reply::ProtocolVersion { accepted } | Reply::Start { accepted } | Reply::Pause { accepted } => {
                p.push(u8::from(*accepted))
            }
            Reply::ControllerVersion { major, minor, bugfix, build } => {
                for v in [major, minor, bugfix, build] {
                    p.extend_from_slice(&v.to_be_bytes());
                }
            }
            Reply::Text(t) => t.write(&mut p)?,
            Reply::SetupOutputs { recipe_id, slots } | Reply::SetupInputs { recipe_id, slots } => {
                if slots.is_empty() {
                    return Err(RtdeError::EmptyRecipe("setup reply"));
                }
                p.push(*recipe_id);
                let names: Vec<&str> = slots.iter().map(|s| s.name()).collect();
                p.extend_from_slice(names.join(",").as_bytes());
            }
            Reply::Data(d) => {
                p.push(d.recipe_id);
                p.extend_from_slice(&d.fields);
            }
        }
        frame(self.kind(), &p)
    }

    /// Decodes one complete package the controller sent.
    pub fn decode(bytes: &[u8]) -> Result<Reply, RtdeError> {
        let (k, payload) = split(bytes)?;
        let mut r = Cursor::new(payload);
        let reply = match k {
            kind::PROTOCOL_VERSION => return Ok(Reply::ProtocolVersion { accepted: accepted(&mut r, k)? }),
            kind::START => return Ok(Reply::Start { accepted: accepted(&mut r, k)? }),
            kind::PAUSE => return Ok(Reply::Pause { accepted: accepted(&mut r, k)? }),
            kind::CONTROLLER_VERSION => Reply::ControllerVersion {
                major: r.u32("controller version")?,
                minor: r.u32("controller version")?,
                bugfix: r.u32("controller version")?,
                build: r.u32("controller version")?,
            },
            kind::TEXT => Reply::Text(TextMessage::read(&mut r)?),
            kind::SETUP_OUTPUTS | kind::SETUP_INPUTS => {
                let recipe_id = r.u8("recipe id")?;
                let what = if k == kind::SETUP_OUTPUTS { "setup outputs reply" } else { "setup inputs reply" };
                let slots = split_names(r.rest_text("recipe types")?, what)?
                    .iter()
                    .map(|s| Slot::parse(s))
                    .collect::<Result<Vec<_>, _>>()?;
                if k == kind::SETUP_OUTPUTS {
                    Reply::SetupOutputs { recipe_id, slots }
                } else {
                    Reply::SetupInputs { recipe_id, slots }
                }
            }
            kind::DATA => {
                let recipe_id = r.u8("recipe id")?;
                Reply::Data(DataPackage { recipe_id, fields: r.rest().to_vec() })
            }
            other => return Err(RtdeError::UnknownType(other)),
        };
        r.done(k)?;
        Ok(reply)
    }
}

/// A recipe: the id and field types a setup reply announced.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recipe {
    /// Recipe id.
    pub id: u8,
    /// Field types in order.
    pub types: Vec<FieldType>,
}

impl Recipe {
    /// Bytes of one data package's fields.
    pub fn fields_len(&self) -> usize {
        self.types.iter().map(|t| t.size()).sum()
    }

    /// Encodes `values` (one per field, matching types) as a data package.
    pub fn encode(&self, values: &[Value]) -> Result<DataPackage, RtdeError> {
        if values.len() != self.types.len() {
            return Err(RtdeError::FieldCount { recipe: self.id, expected: self.types.len(), got: values.len() });
        }
        let mut fields = Vec::with_capacity(self.fields_len());
        for (index, (v, t)) in values.iter().zip(&self.types).enumerate() {
            if v.field_type() != *t {
                return Err(RtdeError::ValueType { index, expected: t.name(), got: v.field_type().name() });
            }
            v.write(&mut fields);
        }
        Ok(DataPackage { recipe_id: self.id, fields })
    }

    /// Decodes a data package of this recipe; the package must hold exactly its fields.
    pub fn decode(&self, d: &DataPackage) -> Result<Vec<Value>, RtdeError> {
        if d.recipe_id != self.id {
            return Err(RtdeError::RecipeId { expected: self.id, got: d.recipe_id });
        }
        let mut r = Cursor::new(&d.fields);
        let values = self.types.iter().map(|&t| Value::read(t, &mut r)).collect::<Result<Vec<_>, _>>()?;
        r.done(kind::DATA)?;
        Ok(values)
    }
}

/// Why a package could not be read from a stream.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The stream failed or closed.
    #[error("RTDE stream: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes were not a valid package.
    #[error("RTDE package: {0}")]
    Rtde(#[from] RtdeError),
}

/// Reads one complete package (header included) from a byte stream.
pub fn read_package(r: &mut impl Read) -> Result<Vec<u8>, ReadError> {
    let mut header = [0u8; HEADER_LEN];
    r.read_exact(&mut header)?;
    let declared = usize::from(u16::from_be_bytes([header[0], header[1]]));
    if declared < HEADER_LEN {
        return Err(RtdeError::SizeMismatch { declared, actual: HEADER_LEN }.into());
    }
    if !kind::ALL.contains(&header[2]) {
        return Err(RtdeError::UnknownType(header[2]).into());
    }
    let mut bytes = vec![0u8; declared];
    bytes[..HEADER_LEN].copy_from_slice(&header);
    r.read_exact(&mut bytes[HEADER_LEN..])?;
    Ok(bytes)
}

/// Feeds arbitrary bytes through every decoder; used by the fuzz target and the stable
/// mutation test. Returns how many decoders accepted the input. Any decoded package is
/// re-encoded and decoded again, and must come back byte-identical.
pub fn exercise(bytes: &[u8]) -> usize {
    let mut ok = 0;
    if let Ok(req) = Request::decode(bytes) {
        ok += 1;
        let again = req.encode().expect("a decoded request should re-encode");
        assert_eq!(again, bytes, "request round trip");
    }
    if let Ok(rep) = Reply::decode(bytes) {
        ok += 1;
        let again = rep.encode().expect("a decoded reply should re-encode");
        assert_eq!(again, bytes, "reply round trip");
    }
    // The first byte picks a recipe of up to 8 field types from the next bytes.
    if let Some((&n, rest)) = bytes.split_first() {
        let n = usize::from(n % 9).min(rest.len());
        let types: Vec<FieldType> = rest[..n].iter().map(|b| FieldType::ALL[usize::from(*b) % 10]).collect();
        let recipe = Recipe { id: 1, types };
        let data = DataPackage { recipe_id: 1, fields: rest[n..].to_vec() };
        if let Ok(values) = recipe.decode(&data) {
            ok += 1;
            let again = recipe.encode(&values).expect("decoded values should re-encode");
            assert_eq!(again.fields, data.fields, "data round trip");
        }
    }
    let mut stream = bytes;
    while let Ok(p) = read_package(&mut stream) {
        ok += usize::from(split(&p).is_ok());
    }
    ok
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_value(t: FieldType, seed: u32) -> Value {
        let f = f64::from(seed) * 0.37 - 1.5;
        match t {
            FieldType::Bool => Value::Bool(seed % 2 == 1),
            FieldType::Uint8 => Value::Uint8(seed as u8),
            FieldType::Uint32 => Value::Uint32(seed.wrapping_mul(2_654_435_761)),
            FieldType::Uint64 => Value::Uint64(u64::from(seed) << 40 | 7),
            FieldType::Int32 => Value::Int32(-(seed as i32) * 1000),
            FieldType::Double => Value::Double(f),
            FieldType::Vector3d => Value::Vector3d([f, -f, f * 2.0]),
            FieldType::Vector6d => Value::Vector6d([f, 1.0, -2.5, f64::MAX, f64::MIN_POSITIVE, -0.0]),
            FieldType::Vector6Int32 => Value::Vector6Int32([i32::MIN, -1, 0, 1, i32::MAX, seed as i32]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0, 1, u32::MAX, seed, 5, 6]),
        }
    }

    fn all_requests() -> Vec<Request> {
        vec![
            Request::ProtocolVersion(2),
            Request::ControllerVersion,
            Request::Text(TextMessage { message: "hello".into(), source: "dtppo".into(), level: TextMessage::INFO }),
            Request::Text(TextMessage { message: String::new(), source: String::new(), level: 0 }),
            Request::SetupOutputs { frequency: 125.0, names: vec!["timestamp".into(), "actual_q".into()] },
            Request::SetupInputs { names: vec!["input_int_register_24".into()] },
            Request::Start,
            Request::Pause,
            Request::Data(DataPackage { recipe_id: 3, fields: vec![1, 2, 3] }),
            Request::Data(DataPackage { recipe_id: 3, fields: vec![] }),
        ]
    }

    fn all_replies() -> Vec<Reply> {
        vec![
            Reply::ProtocolVersion { accepted: true },
            Reply::ProtocolVersion { accepted: false },
            Reply::ControllerVersion { major: 5, minor: 11, bugfix: 3, build: 123_456 },
            Reply::Text(TextMessage { message: "protective stop".into(), source: "Controller".into(), level: 1 }),
            Reply::SetupOutputs { recipe_id: 1, slots: vec![Slot::Type(FieldType::Double), Slot::NotFound] },
            Reply::SetupInputs { recipe_id: 2, slots: vec![Slot::Type(FieldType::Int32), Slot::InUse] },
            Reply::Start { accepted: true },
            Reply::Pause { accepted: false },
            Reply::Data(DataPackage { recipe_id: 1, fields: vec![0; 48] }),
        ]
    }

    #[test]
    fn every_request_and_reply_round_trips() {
        for p in all_requests() {
            let bytes = p.encode().expect("encodes");
            assert_eq!(usize::from(u16::from_be_bytes([bytes[0], bytes[1]])), bytes.len());
            assert_eq!(Request::decode(&bytes).expect("decodes"), p);
            assert!(exercise(&bytes) >= 1);
        }
        for p in all_replies() {
            let bytes = p.encode().expect("encodes");
            assert_eq!(Reply::decode(&bytes).expect("decodes"), p);
        }
    }

    #[test]
    fn every_field_type_round_trips_in_a_recipe() {
        let types: Vec<FieldType> = FieldType::ALL.iter().chain(FieldType::ALL.iter().rev()).copied().collect();
        let recipe = Recipe { id: 7, types: types.clone() };
        let values: Vec<Value> = types.iter().enumerate().map(|(i, &t)| sample_value(t, i as u32 + 1)).collect();
        let d = recipe.encode(&values).expect("encodes");
        assert_eq!(d.fields.len(), recipe.fields_len());
        let back = recipe.decode(&d).expect("decodes");
        assert_eq!(back, values);
        // Through a whole package too.
        let bytes = Reply::Data(d.clone()).encode().expect("frames");
        let Reply::Data(d2) = Reply::decode(&bytes).expect("decodes") else { panic!("a data package") };
        assert_eq!(recipe.decode(&d2).expect("decodes"), values);
        for t in FieldType::ALL {
            assert_eq!(FieldType::from_name(t.name()), Some(t));
            let mut out = Vec::new();
            Value::zero(t).write(&mut out);
            assert_eq!(out.len(), t.size(), "{t:?}");
        }
    }

    #[test]
    fn big_endian_layout_matches_the_protocol() {
        let bytes = Request::ProtocolVersion(2).encode().expect("encodes");
        assert_eq!(bytes, vec![0, 5, b'V', 0, 2]);
        let bytes = Request::SetupInputs { names: vec!["a".into(), "b".into()] }.encode().expect("encodes");
        assert_eq!(bytes, vec![0, 6, b'I', b'a', b',', b'b']);
        let r = Recipe { id: 9, types: vec![FieldType::Int32, FieldType::Double] };
        let d = r.encode(&[Value::Int32(-2), Value::Double(1.0)]).expect("encodes");
        assert_eq!(d.fields, vec![0xff, 0xff, 0xff, 0xfe, 0x3f, 0xf0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn malformed_packages_are_errors() {
        // Short packet: fewer bytes than a header.
        assert!(matches!(Request::decode(&[0, 3]), Err(RtdeError::Short { .. })));
        assert!(matches!(Reply::decode(&[]), Err(RtdeError::Short { .. })));
        // Wrong size field: larger, smaller than the header, or smaller than the bytes.
        assert!(matches!(Request::decode(&[0, 9, b'S']), Err(RtdeError::SizeMismatch { declared: 9, actual: 3 })));
        assert!(matches!(Request::decode(&[0, 2, b'S']), Err(RtdeError::SizeMismatch { .. })));
        assert!(matches!(Request::decode(&[0, 3, b'S', 0]), Err(RtdeError::SizeMismatch { .. })));
        // Unknown type.
        assert_eq!(Request::decode(&[0, 3, b'X']), Err(RtdeError::UnknownType(b'X')));
        // A payload too short for its fields.
        assert!(matches!(Request::decode(&[0, 4, b'V', 2]), Err(RtdeError::Short { .. })));
        assert!(matches!(Reply::decode(&[0, 7, b'v', 0, 0, 0, 5]), Err(RtdeError::Short { .. })));
        // Trailing bytes.
        assert!(matches!(Reply::decode(&[0, 5, b'S', 1, 1]), Err(RtdeError::Trailing { .. })));
        // Truncated recipe: an unknown (cut) type name and an empty list.
        let mut p = vec![0, 0, b'O', 1];
        p.extend_from_slice(b"DOUBLE,VECTOR6");
        p[1] = p.len() as u8;
        assert_eq!(Reply::decode(&p), Err(RtdeError::UnknownFieldType("VECTOR6".into())));
        assert!(matches!(Reply::decode(&[0, 4, b'I', 1]), Err(RtdeError::EmptyRecipe(_))));
        // A data package shorter or longer than its recipe.
        let r = Recipe { id: 1, types: vec![FieldType::Vector6d, FieldType::Int32] };
        let short = DataPackage { recipe_id: 1, fields: vec![0; 50] };
        assert!(matches!(r.decode(&short), Err(RtdeError::Short { what: "INT32", .. })));
        let long = DataPackage { recipe_id: 1, fields: vec![0; 53] };
        assert!(matches!(r.decode(&long), Err(RtdeError::Trailing { extra: 1, .. })));
        assert!(matches!(
            r.decode(&DataPackage { recipe_id: 2, fields: vec![0; 52] }),
            Err(RtdeError::RecipeId { .. })
        ));
        // Oversize text: a length byte past the end, and text too long to encode.
        assert!(matches!(Reply::decode(&[0, 6, b'M', 200, b'a', b'b']), Err(RtdeError::Short { .. })));
        let long_text = TextMessage { message: "x".repeat(256), source: String::new(), level: 3 };
        assert!(matches!(Request::Text(long_text).encode(), Err(RtdeError::TooLong { len: 256, .. })));
        let huge = Request::SetupInputs { names: vec!["n".repeat(70_000)] };
        assert!(matches!(huge.encode(), Err(RtdeError::TooLong { what: "package", .. })));
        // Not UTF-8.
        assert!(matches!(Request::decode(&[0, 4, b'I', 0xff]), Err(RtdeError::NotText { .. })));
        // Wrong values for a recipe.
        assert!(matches!(r.encode(&[Value::Int32(1)]), Err(RtdeError::FieldCount { .. })));
        assert!(matches!(r.encode(&[Value::Int32(1), Value::Int32(1)]), Err(RtdeError::ValueType { index: 0, .. })));
    }

    #[test]
    fn streams_are_framed_by_the_size_field() {
        let mut bytes = Request::Start.encode().expect("encodes");
        bytes.extend(Request::ProtocolVersion(2).encode().expect("encodes"));
        let mut s = bytes.as_slice();
        assert_eq!(Request::decode(&read_package(&mut s).expect("first")).expect("ok"), Request::Start);
        assert_eq!(Request::decode(&read_package(&mut s).expect("second")).expect("ok"), Request::ProtocolVersion(2));
        assert!(matches!(read_package(&mut s), Err(ReadError::Io(_))));
        let mut bad: &[u8] = &[0, 1, b'S'];
        assert!(matches!(read_package(&mut bad), Err(ReadError::Rtde(RtdeError::SizeMismatch { .. }))));
        let mut bad: &[u8] = &[0, 9, b'Z', 0, 0, 0, 0, 0, 0];
        assert!(matches!(read_package(&mut bad), Err(ReadError::Rtde(RtdeError::UnknownType(b'Z')))));
    }

    /// The stable stand-in for `cargo fuzz`: random and mutated packages through every
    /// decoder; `exercise` panics on any round-trip mismatch, and the decoders must never
    /// panic on their own.
    #[test]
    fn random_and_mutated_bytes_never_panic() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
        let mut seeds: Vec<Vec<u8>> = all_requests().iter().map(|p| p.encode().expect("encodes")).collect();
        seeds.extend(all_replies().iter().map(|p| p.encode().expect("encodes")));
        let mut accepted = 0;
        for i in 0..200_000 {
            let mut bytes = if i % 4 == 0 {
                let n = rng.random_range(0..64);
                (0..n).map(|_| rng.random()).collect()
            } else {
                seeds[rng.random_range(0..seeds.len())].clone()
            };
            for _ in 0..rng.random_range(1..4) {
                match rng.random_range(0..5) {
                    0 if !bytes.is_empty() => {
                        let j = rng.random_range(0..bytes.len());
                        bytes[j] = rng.random();
                    }
                    1 if !bytes.is_empty() => {
                        bytes.truncate(rng.random_range(0..bytes.len()));
                    }
                    2 => bytes.push(rng.random()),
                    3 if bytes.len() >= 2 => {
                        // Keep the size field consistent so decoding goes past the header.
                        let n = bytes.len() as u16;
                        bytes[..2].copy_from_slice(&n.to_be_bytes());
                    }
                    _ => {}
                }
            }
            accepted += exercise(&bytes);
        }
        assert!(accepted > 10_000, "mutations should still reach the payload decoders ({accepted})");
    }
}
