//! Recipe fields: their types, their values, and the [`Recipe`] that encodes and decodes
//! a data package's fields in order.

use super::frame::{Cursor, RtdeError, kind};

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

    pub(super) fn write(&self, out: &mut Vec<u8>) {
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

/// A data package ('U'): the recipe id and the still-encoded fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataPackage {
    /// Recipe id.
    pub recipe_id: u8,
    /// Fields in recipe order, encoded.
    pub fields: Vec<u8>,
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
