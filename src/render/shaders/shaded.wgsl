// Lambert-shaded scene shader. Each instance carries camera_from_mesh (f64 on the CPU, then f32), the
// normal matrix (inverse transpose of its 3x3 part) and a colour; lights are given in the camera frame
// (OpenCV axes). Planes are drawn from both sides, so the normal is flipped on back faces.

struct Light {
    // w = 0: xyz is the direction towards the light; w = 1: xyz is the light position
    position: vec4<f32>,
    intensity: vec4<f32>,
};

struct Frame {
    clip_from_camera: mat4x4<f32>,
    ambient: vec4<f32>,
    light_count: vec4<u32>,
    lights: array<Light, 4>,
};

@group(0) @binding(0) var<uniform> frame: Frame;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) m0: vec4<f32>,
    @location(3) m1: vec4<f32>,
    @location(4) m2: vec4<f32>,
    @location(5) m3: vec4<f32>,
    @location(6) n0: vec4<f32>,
    @location(7) n1: vec4<f32>,
    @location(8) n2: vec4<f32>,
    @location(9) colour: vec4<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) p_in_camera: vec3<f32>,
    @location(1) n_in_camera: vec3<f32>,
    @location(2) colour: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let camera_from_mesh = mat4x4<f32>(v.m0, v.m1, v.m2, v.m3);
    let normal_matrix = mat3x3<f32>(v.n0.xyz, v.n1.xyz, v.n2.xyz);
    let p = camera_from_mesh * vec4<f32>(v.position, 1.0);
    var out: VertexOut;
    out.clip = frame.clip_from_camera * p;
    out.p_in_camera = p.xyz;
    out.n_in_camera = normal_matrix * v.normal;
    out.colour = v.colour.rgb;
    return out;
}

@fragment
fn fs_main(in: VertexOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    var n = normalize(in.n_in_camera);
    if (!front) {
        n = -n;
    }
    var light = frame.ambient.rgb;
    for (var i = 0u; i < min(frame.light_count.x, 4u); i = i + 1u) {
        let l = frame.lights[i];
        var to_light = l.position.xyz;
        if (l.position.w > 0.5) {
            to_light = l.position.xyz - in.p_in_camera;
        }
        let lambert = max(dot(n, normalize(to_light)), 0.0);
        light = light + l.intensity.rgb * lambert;
    }
    return vec4<f32>(clamp(in.colour * light, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}
