<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: an envmap (envmap_sky.hdr, RGBE, from python -m scenes.make_envmap: sky gradient, dim ground, a sun blob; turned 40 deg about y) is the only light, seen directly above the floor; a rough metal sphere needs MIS between the map and the BSDF. Gaussian filter (the default). -->
<scene version="3.0.0">
    <default name="width" value="32"/>
    <default name="height" value="32"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world"><lookat origin="0, 1.6, 5" target="0, 0.8, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
        </film>
    </sensor>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate x="-0.8" y="0.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
    </shape>
    <shape type="sphere" id="ball">
        <point name="center" x="0.8" y="0.6" z="0.3"/>
        <float name="radius" value="0.6"/>
        <bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf>
    </shape>
    <emitter type="envmap" id="sky">
        <string name="filename" value="envmap_sky.hdr"/>
        <float name="scale" value="1.5"/>
        <transform name="to_world"><rotate y="1" angle="40"/></transform>
    </emitter>
</scene>
