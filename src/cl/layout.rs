//! One source of truth for host↔device structs: each `#[repr(C)]` Pod struct declares its fields
//! once with their OpenCL types ([`cl_layout!`]); the OpenCL `typedef struct` is generated from that,
//! and a test kernel reports `sizeof`/`offsetof` on the device to check both sides agree.

/// A field of a device struct: name, OpenCL type (`"float[3]"`, `"uint"`), host byte offset.
#[derive(Clone, Debug)]
pub struct ClField {
    pub name: &'static str,
    pub cl_type: &'static str,
    pub offset: usize,
    /// The Rust field's OpenCL spelling (`"float[3]"` for `[f32; 3]`), from its type: the
    /// declared `cl_type` must equal it ([`check_types`]), so that a `u32` declared `"float"`
    /// cannot pass the device's offset probe.
    pub host_type: String,
}

/// The OpenCL scalar or array type a Rust field type stands for.
pub trait ClType {
    fn cl_spelling() -> String;
}
impl ClType for f32 {
    fn cl_spelling() -> String {
        "float".into()
    }
}
impl ClType for u32 {
    fn cl_spelling() -> String {
        "uint".into()
    }
}
impl ClType for i32 {
    fn cl_spelling() -> String {
        "int".into()
    }
}
impl<T: ClType, const N: usize> ClType for [T; N] {
    fn cl_spelling() -> String {
        format!("{}[{N}]", T::cl_spelling())
    }
}

/// The OpenCL spelling of the field that `get` reads (the closure only names the field's type).
pub fn host_type<S, F: ClType>(_get: fn(&S) -> &F) -> String {
    F::cl_spelling()
}

/// Fields whose declared OpenCL type differs from their Rust type's: `(field, declared, host)`.
pub fn check_types<T: ClLayout>() -> Vec<(&'static str, &'static str, String)> {
    T::cl_fields()
        .into_iter()
        .filter(|f| f.cl_type != f.host_type)
        .map(|f| (f.name, f.cl_type, f.host_type))
        .collect()
}

pub trait ClLayout: bytemuck::Pod {
    const CL_NAME: &'static str;
    fn cl_fields() -> Vec<ClField>;
}

/// Declares the OpenCL view of a Pod struct: `cl_layout!(Node, "Node", { center: "float[3]", .. })`.
#[macro_export]
macro_rules! cl_layout {
    ($t:ty, $name:literal, { $($f:ident : $cl:literal),* $(,)? }) => {
        impl $crate::cl::layout::ClLayout for $t {
            const CL_NAME: &'static str = $name;
            fn cl_fields() -> Vec<$crate::cl::layout::ClField> {
                vec![$($crate::cl::layout::ClField {
                    name: stringify!($f),
                    cl_type: $cl,
                    offset: std::mem::offset_of!($t, $f),
                    host_type: $crate::cl::layout::host_type(|v: &$t| &v.$f),
                }),*]
            }
        }
    };
}

/// `typedef struct { float center[3]; ... } Node;`
pub fn cl_typedef<T: ClLayout>() -> String {
    let mut s = String::from("typedef struct {\n");
    for f in T::cl_fields() {
        match f.cl_type.split_once('[') {
            Some((base, n)) => s.push_str(&format!("    {base} {}[{n};\n", f.name)),
            None => s.push_str(&format!("    {} {};\n", f.cl_type, f.name)),
        }
    }
    s.push_str(&format!("}} {};\n", T::CL_NAME));
    s
}

/// Source of a kernel that writes `sizeof` and every field's `offsetof` of `T` into `out`.
pub fn cl_layout_probe<T: ClLayout>() -> String {
    // OpenCL C has no offsetof: measure the distance inside a private instance.
    let mut s = format!(
        "__kernel void layout_{n}(__global uint* out) {{\n    {n} v;\n    __private char* base = (__private char*)&v;\n    out[0] = sizeof({n});\n",
        n = T::CL_NAME
    );
    for (i, f) in T::cl_fields().iter().enumerate() {
        s.push_str(&format!(
            "    out[{}] = (uint)((__private char*)&v.{} - base);\n",
            i + 1,
            f.name
        ));
    }
    s.push_str("}\n");
    s
}

/// What the host expects the probe to report: size, then field offsets.
pub fn host_layout<T: ClLayout>() -> Vec<u32> {
    let mut v = vec![std::mem::size_of::<T>() as u32];
    v.extend(T::cl_fields().iter().map(|f| f.offset as u32));
    v
}
