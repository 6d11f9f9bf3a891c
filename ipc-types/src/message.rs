//! The one definition of a message: the `message!` macro writes, from one list of fields, the
//! `#[repr(C)]` struct that crosses shared memory, its [`crate::Layout`] row (what clients in
//! other languages check their mirrors against), its JSON form and schema ([`crate::json`]) and
//! its iceoryx2 type name, the one [`crate::service::SPECS`] names.

use std::fmt::Debug;

use crate::json::{Field, JsonError};

/// What shared memory asks of a message: iceoryx2's `ZeroCopySend` with the `shm` feature,
/// nothing without it (the types alone).
#[cfg(feature = "shm")]
pub trait Wire: iceoryx2::prelude::ZeroCopySend {}
#[cfg(feature = "shm")]
impl<T: iceoryx2::prelude::ZeroCopySend> Wire for T {}
/// What shared memory asks of a message: iceoryx2's `ZeroCopySend` with the `shm` feature,
/// nothing without it (the types alone).
#[cfg(not(feature = "shm"))]
pub trait Wire {}
#[cfg(not(feature = "shm"))]
impl<T> Wire for T {}

/// A message that crosses shared memory, with everything derived from its definition.
pub trait Message: Wire + Field + Copy + Debug + PartialEq + 'static {
    /// The iceoryx2 type name (`isochron::RobotState`): every process must agree on it.
    const TYPE_NAME: &'static str;

    /// Its size, alignment and field offsets.
    fn layout() -> crate::Layout;

    /// The message's sequence number, for those that count theirs (a gap is a loss).
    fn seq(&self) -> Option<u64> {
        None
    }

    /// When the sender stamped it, CLOCK_MONOTONIC ns, for those that carry a stamp (0: unknown).
    fn stamp_ns(&self) -> Option<u64> {
        None
    }

    /// The JSON form, as bytes.
    fn to_json_vec(&self) -> Vec<u8> {
        // A `Value`'s text cannot fail to form (its keys are strings).
        self.to_json().to_string().into_bytes()
    }

    /// The message back from its JSON form.
    fn from_json_slice(data: &[u8]) -> Result<Self, JsonError> {
        let v: serde_json::Value =
            serde_json::from_slice(data).map_err(|e| JsonError::new(format!("not JSON: {e}")))?;
        Self::from_json(&v)
    }

    /// The JSON Schema of the JSON form, titled with the type name.
    fn json_schema() -> serde_json::Value {
        let mut schema = Self::schema();
        if let serde_json::Value::Object(m) = &mut schema {
            m.insert("$schema".into(), "https://json-schema.org/draft/2020-12/schema".into());
            m.insert("title".into(), Self::TYPE_NAME.into());
        }
        schema
    }
}

/// A `#[repr(u32)]` enum whose discriminant crosses shared memory (made by `wire_enum!`).
pub trait WireEnum: Copy + TryFrom<u32> + Into<u32> + 'static {
    /// The enum's name.
    const ENUM_NAME: &'static str;
    /// Every variant, in declaration order.
    const ALL_VARIANTS: &'static [Self];
    /// The variant's name in JSON: the name configs and the CLI use, where it has one, else
    /// its Rust name.
    fn label(self) -> &'static str;
}

/// Defines a message: its struct, layout, JSON form and type name, from one list of fields
/// (see [`crate::json`] for the forms a field may name after `=>`).
macro_rules! message {
    (
        #[message($type_name:literal $(, seq = $seq:ident)? $(, stamp = $stamp:ident)?)]
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                pub $field:ident : $ty:ty $(=> $codec:ident $(($($arg:tt)*))?)?,
            )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name($type_name))]
        #[repr(C)]
        pub struct $name {
            $($(#[doc = $doc])* pub $field: $ty,)+
        }

        impl $crate::json::Field for $name {
            fn to_json(&self) -> serde_json::Value {
                let mut m = serde_json::Map::new();
                $(field_json!(insert m self $field [$($codec $(($($arg)*))?)?]);)+
                serde_json::Value::Object(m)
            }

            fn from_json(v: &serde_json::Value) -> Result<Self, $crate::json::JsonError> {
                let obj = $crate::json::object(v)?;
                Ok(Self {
                    $($field: {
                        let v = $crate::json::get(obj, stringify!($field))?;
                        field_json!(read v [$($codec $(($($arg)*))?)?]).map_err(|e| e.in_field(stringify!($field)))?
                    },)+
                })
            }

            fn schema() -> serde_json::Value {
                let mut props = serde_json::Map::new();
                $(field_json!(schema props $field $ty [$($codec $(($($arg)*))?)?] concat!($($doc, "\n",)* ""));)+
                serde_json::json!({ "type": "object", "properties": props, "required": [$(stringify!($field)),+] })
            }
        }

        impl $crate::Message for $name {
            const TYPE_NAME: &'static str = $type_name;

            fn layout() -> $crate::Layout {
                $crate::Layout {
                    type_name: $type_name,
                    size: std::mem::size_of::<$name>(),
                    align: std::mem::align_of::<$name>(),
                    fields: vec![$((stringify!($field), std::mem::offset_of!($name, $field)),)+],
                }
            }

            $(fn seq(&self) -> Option<u64> {
                Some(self.$seq)
            })?

            $(fn stamp_ns(&self) -> Option<u64> {
                Some(self.$stamp)
            })?
        }
    };
}

/// One field's part of [`message!`]'s JSON form: written, read and described.
macro_rules! field_json {
    (insert $m:ident $s:tt $f:ident []) => {
        $m.insert(stringify!($f).into(), $crate::json::Field::to_json(&$s.$f));
    };
    (insert $m:ident $s:tt $f:ident [len($n:ident)]) => {
        $m.insert(stringify!($f).into(), $crate::json::prefix(&$s.$f, $s.$n));
    };
    (insert $m:ident $s:tt $f:ident [text]) => {
        $m.insert(stringify!($f).into(), $crate::json::text(&$s.$f));
    };
    (insert $m:ident $s:tt $f:ident [code($e:ty)]) => {
        $m.insert(stringify!($f).into(), $crate::json::code::<$e>($s.$f));
    };
    (insert $m:ident $s:tt $f:ident [flag]) => {
        $m.insert(stringify!($f).into(), $crate::json::flag($s.$f));
    };
    (insert $m:ident $s:tt $f:ident [bits($($names:tt)+)]) => {
        $m.insert(stringify!($f).into(), $crate::json::Field::to_json(&$s.$f));
        $m.insert(concat!(stringify!($f), "_names").into(), $crate::json::bit_names($s.$f, &$($names)+));
    };

    (read $v:ident []) => { $crate::json::Field::from_json($v) };
    (read $v:ident [len($n:ident)]) => { $crate::json::read_prefix($v) };
    (read $v:ident [text]) => { $crate::json::read_text($v) };
    (read $v:ident [code($e:ty)]) => { $crate::json::read_code::<$e>($v) };
    (read $v:ident [flag]) => { $crate::json::read_flag($v) };
    (read $v:ident [bits($($names:tt)+)]) => { <u32 as $crate::json::Field>::from_json($v) };

    (schema $p:ident $f:ident $t:ty [] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described(<$t as $crate::json::Field>::schema(), $doc));
    };
    (schema $p:ident $f:ident $t:ty [len($n:ident)] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described(<$t as $crate::json::Prefixed>::prefix_schema(), $doc));
    };
    (schema $p:ident $f:ident $t:ty [text] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described(<$t as $crate::json::TextField>::text_schema(), $doc));
    };
    (schema $p:ident $f:ident $t:ty [code($e:ty)] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described($crate::json::code_schema::<$e>(), $doc));
    };
    (schema $p:ident $f:ident $t:ty [flag] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described($crate::json::flag_schema(), $doc));
    };
    (schema $p:ident $f:ident $t:ty [bits($($names:tt)+)] $doc:expr) => {
        $p.insert(stringify!($f).into(), $crate::json::described(<u32 as $crate::json::Field>::schema(), $doc));
        $p.insert(
            concat!(stringify!($f), "_names").into(),
            $crate::json::described($crate::json::bit_names_schema(), concat!("The bits of `", stringify!($f), "` set, by name.")),
        );
    };
}
