<!-- Malformed XML: <link> closed by </joint>. Expect MalformedXml. -->
<robot name="bad">
  <link name="base">
</joint>
</robot>
