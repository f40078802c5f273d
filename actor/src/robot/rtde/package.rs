//! Every package both sides send: [`Request`] (client → controller) and [`Reply`]
//! (controller → client), with their text messages and setup slots, encoded to and
//! decoded from complete packages.

use super::field::{DataPackage, FieldType};
use super::frame::{Cursor, MAX_TEXT_LEN, RtdeError, frame, kind, split};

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
