<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <job>
      <id>12</id>
      <size>8</size>
      <mode>interpolation</mode>
      <overlap>0</overlap>
      <bugtracker></bugtracker>
      <created>2024-03-01 10:00:00.000000+00:00</created>
      <updated>2024-03-01 10:30:00.000000+00:00</updated>
      <subset>default</subset>
      <start_frame>0</start_frame>
      <stop_frame>7</stop_frame>
      <frame_filter></frame_filter>
      <segments>
        <segment>
          <id>12</id>
          <start>0</start>
          <stop>7</stop>
          <url>http://localhost:8080/api/jobs/12</url>
        </segment>
      </segments>
      <owner>
        <username>admin</username>
        <email></email>
      </owner>
      <assignee></assignee>
      <labels>
        <label>
          <name>drone</name>
          <color>#fa3253</color>
          <type>rectangle</type>
          <attributes>
          </attributes>
        </label>
        <label>
          <name>bird</name>
          <color>#33ddff</color>
          <type>any</type>
          <attributes>
          </attributes>
        </label>
      </labels>
      <original_size>
        <width>640</width>
        <height>360</height>
      </original_size>
    </job>
    <dumped>2024-03-01 10:31:00.000000+00:00</dumped>
  </meta>
  <track id="0" label="drone" source="manual">
    <box frame="0" keyframe="1" outside="0" occluded="0" xtl="100.00" ytl="50.00" xbr="140.00" ybr="80.00" z_order="0">
    </box>
    <box frame="1" keyframe="0" outside="0" occluded="0" xtl="102.00" ytl="51.00" xbr="142.00" ybr="81.00" z_order="0">
    </box>
    <box frame="2" keyframe="1" outside="0" occluded="0" xtl="104.00" ytl="52.00" xbr="144.00" ybr="82.00" z_order="0">
    </box>
    <box frame="3" keyframe="1" outside="0" occluded="1" xtl="106.50" ytl="53.25" xbr="146.50" ybr="83.25" z_order="0">
    </box>
    <box frame="4" keyframe="1" outside="1" occluded="0" xtl="106.50" ytl="53.25" xbr="146.50" ybr="83.25" z_order="0">
    </box>
    <box frame="6" keyframe="1" outside="0" occluded="0" xtl="112.00" ytl="56.00" xbr="152.00" ybr="86.00" z_order="0">
    </box>
    <box frame="7" keyframe="0" outside="0" occluded="0" xtl="114.00" ytl="57.00" xbr="154.00" ybr="87.00" z_order="0">
    </box>
  </track>
  <track id="1" label="bird" source="auto">
    <box frame="2" keyframe="1" outside="0" occluded="0" xtl="300.00" ytl="150.00" xbr="320.00" ybr="200.00" z_order="0">
    </box>
    <box frame="5" keyframe="1" outside="0" occluded="0" xtl="306.00" ytl="156.00" xbr="326.00" ybr="206.00" z_order="0">
    </box>
  </track>
  <track id="2" label="bird" source="manual">
    <polygon frame="0" keyframe="1" outside="0" occluded="0" points="10.00,10.00;20.00,10.00;20.00,20.00" z_order="0">
    </polygon>
  </track>
</annotations>
