// HairBrush renderer shaders: shaded head, textured hair cards with Kajiya–Kay highlights, guide tubes.

struct Globals {
    view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    light_dir: vec4<f32>,
    fill_dir: vec4<f32>,
};

struct Layer {
    color: vec4<f32>,     // rgb tint, a = opacity
    params: vec4<f32>,    // x: kind (0 head, 1 hair, 2 guide), y: alpha cutoff
};

@group(0) @binding(0) var<uniform> globals: Globals;
@group(0) @binding(1) var hair_texture: texture_2d<f32>;
@group(0) @binding(2) var hair_sampler: sampler;
@group(1) @binding(0) var<uniform> layer: Layer;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
    @location(3) tangent: vec3<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
    @location(3) tangent: vec3<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var out: VertexOut;
    out.clip = globals.view_proj * vec4<f32>(v.position, 1.0);
    out.world = v.position;
    out.normal = v.normal;
    out.uv = v.uv;
    out.tangent = v.tangent;
    return out;
}

fn kajiya_kay(t: vec3<f32>, n: vec3<f32>, l: vec3<f32>, v: vec3<f32>, shift: f32, exponent: f32) -> f32 {
    let h = normalize(l + v);
    let ts = normalize(t + shift * n);
    let th = dot(ts, h);
    let s = sqrt(max(1.0 - th * th, 0.0));
    return pow(s, exponent);
}

@fragment
fn fs_main(in: VertexOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    let kind = layer.params.x;
    var n = normalize(in.normal);
    if (!front) {
        n = -n;
    }
    let v = normalize(globals.eye.xyz - in.world);
    let l = normalize(globals.light_dir.xyz);
    let f = normalize(globals.fill_dir.xyz);
    if (kind < 0.5) {
        // Head: Lambert key and fill, a soft rim.
        let diffuse = max(dot(n, l), 0.0) * 0.75 + max(dot(n, f), 0.0) * 0.25 + 0.18;
        let rim = pow(1.0 - max(dot(n, v), 0.0), 3.0) * 0.15;
        return vec4<f32>(layer.color.rgb * diffuse + vec3<f32>(rim), 1.0);
    }
    if (kind > 1.5) {
        // Guide tubes: bright, lightly shaded green.
        let diffuse = max(dot(n, l), 0.0) * 0.5 + 0.55;
        return vec4<f32>(layer.color.rgb * diffuse, layer.color.a);
    }
    // Hair cards.
    let texel = textureSample(hair_texture, hair_sampler, in.uv);
    let t = normalize(in.tangent);
    let tl = dot(t, l);
    let wrap = sqrt(max(1.0 - tl * tl, 0.0));
    let diffuse = mix(max(dot(n, l), 0.0), wrap, 0.6) * 0.8 + max(dot(n, f), 0.0) * 0.2 + 0.15;
    let primary = kajiya_kay(t, n, l, v, 0.08, 90.0) * 0.16;
    let secondary = kajiya_kay(t, n, l, v, -0.1, 20.0) * 0.5;
    let base = texel.rgb * layer.color.rgb;
    // Primary highlight: light-coloured; secondary: tinted by the hair (Marschner's TRT lobe).
    let color = base * diffuse + vec3<f32>(primary) * mix(vec3<f32>(1.0), base * 2.0, 0.4) + base * secondary;
    // Roots a little darker (self-shadowing under the outer layer).
    let occlusion = mix(0.65, 1.0, smoothstep(0.0, 0.25, in.uv.y));
    return vec4<f32>(color * occlusion, texel.a * layer.color.a);
}
