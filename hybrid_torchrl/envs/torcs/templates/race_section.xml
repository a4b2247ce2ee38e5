  <section name="$name">
    <attnum name="distance" val="0"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="yes"/>
    <attnum name="laps" val="$laps"/>
    <!-- TORCS takes a car out at this damage and then stops calling its robot, so the client
         would wait for an observation that never comes: the env ends the episode at TORCS's
         usual limit itself (CAR_OUT_DAMAGE) and TORCS never takes the car out. -->
    <attnum name="maximum dammage" val="$max_damage"/>
    <!-- Car i starts (distance to start + (i // rows) * distance between columns + (i % rows) *
         offset within a column) metres behind the start line: the obstacles come first, so
         they stand ahead of the driven car, on the pole side's third for even i and on the
         other third for odd i when there are two rows. -->
    <section name="Starting Grid">
      <attstr name="pole position side" val="$pole"/>
      <attnum name="rows" val="$rows"/>
      <attnum name="distance to start" val="$to_start"/>
      <attnum name="distance between columns" val="$column_distance"/>
      <attnum name="offset within a column" val="$column_offset"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>