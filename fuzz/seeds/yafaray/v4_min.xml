<yafaray_container format_version="4.0.0"><scene>
<material name="m"><type sval="glossy"/><exponent fval="50"/></material>
<material name="lamp"><type sval="light_mat"/><power fval="5"/></material>
<light name="s"><type sval="spherelight"/><from x="0" y="0" z="4"/><radius fval="0.5"/><object_name sval="L"/></light>
<background><type sval="sunsky"/><from x="1" y="1" z="1"/><background_light bval="true"/><add_sun bval="true"/></background>
<object><parameters name="Q"><type sval="mesh"/><is_base_object bval="true"/></parameters>
<p x="0" y="0" z="0"/><p x="1" y="0" z="0"/><p x="1" y="1" z="0"/><p x="0" y="1" z="0"/><material_ref sval="m"/><f a="0" b="1" c="2" d="3"/><smooth angle="40"/></object>
<object><parameters name="L"><type sval="mesh"/><light_name sval="s"/></parameters>
<p x="0" y="0" z="3"/><p x="1" y="0" z="3"/><p x="0" y="1" z="3"/><material_ref sval="lamp"/><f a="0" b="1" c="2"/></object>
<instance><object_ref name="Q"/><matrix m00="1" m01="0" m02="0" m03="5" m10="0" m11="1" m12="0" m13="0" m20="0" m21="0" m22="1" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
<instance><instance_ref id="0"/><matrix m00="2" m01="0" m02="0" m03="0" m10="0" m11="2" m12="0" m13="0" m20="0" m21="0" m22="2" m23="0" m30="0" m31="0" m32="0" m33="1"/></instance>
</scene>
<surface_integrator><parameters name="si"><type sval="photonmapping"/><bounces ival="4"/></parameters></surface_integrator>
<film><parameters name="f"><width ival="40"/><height ival="20"/></parameters>
<camera><type sval="orthographic"/><from x="0" y="0" z="10"/><to x="0" y="0" z="0"/><up x="0" y="1" z="10"/><scale fval="8"/></camera></film>
</yafaray_container>
