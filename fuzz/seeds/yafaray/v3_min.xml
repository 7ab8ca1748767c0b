<scene type="triangle">
<texture name="tex"><type sval="clouds"/></texture>
<material name="m"><type sval="shinydiffusemat"/><color r="0.5" g="0.5" b="0.5"/><diffuse_shader sval="l"/>
<list_element><element sval="shader_node"/><name sval="l"/><type sval="layer"/><input sval="t"/><colfac fval="0.5"/><upper_color r="1" g="1" b="1"/></list_element>
<list_element><element sval="shader_node"/><name sval="t"/><type sval="texture_mapper"/><texture sval="tex"/><texco sval="orco"/><mapping sval="cube"/></list_element></material>
<material name="g"><type sval="glass"/><IOR fval="1.5"/></material>
<material name="b"><type sval="blend_mat"/><material1 sval="m"/><material2 sval="g"/><blend_value fval="0.3"/></material>
<light name="l"><type sval="pointlight"/><from x="0" y="0" z="3"/><power fval="2"/></light>
<light name="a"><type sval="arealight"/><corner x="0" y="0" z="2"/><point1 x="0" y="1" z="2"/><point2 x="1" y="0" z="2"/></light>
<mesh id="1" vertices="4" faces="2" has_orco="true" has_uv="true" type="0">
<p x="-1" y="-1" z="0" ox="-1" oy="-1" oz="0"/><p x="1" y="-1" z="0" ox="1" oy="-1" oz="0"/><p x="1" y="1" z="0" ox="1" oy="1" oz="0"/><p x="-1" y="1" z="0" ox="-1" oy="1" oz="0"/>
<uv u="0" v="0"/><uv u="1" v="0"/><uv u="1" v="1"/><uv u="0" v="1"/>
<set_material sval="b"/><f a="0" b="1" c="2" uv_a="0" uv_b="1" uv_c="2"/><f a="0" b="2" c="3" uv_a="0" uv_b="2" uv_c="3"/></mesh>
<smooth ID="1" angle="30"/>
<instance base_object_id="1"><transform m00="1" m01="0" m02="0" m03="3" m10="0" m11="1" m12="0" m13="0" m20="0" m21="0" m22="1" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
<camera name="cam"><type sval="perspective"/><from x="0" y="-5" z="1"/><to x="0" y="0" z="0"/><up x="0" y="-5" z="2"/><focal fval="1"/><resx ival="32"/><resy ival="24"/></camera>
<background name="bg"><type sval="gradientback"/><ibl bval="true"/></background>
<integrator name="default"><type sval="directlighting"/><raydepth ival="4"/></integrator>
<render><camera_name sval="cam"/><integrator_name sval="default"/><background_name sval="bg"/><width ival="32"/><height ival="24"/><AA_minsamples ival="2"/><filter_type sval="mitchell"/></render>
</scene>
