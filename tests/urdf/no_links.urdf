<!-- A <robot> with no links. Expect NoLinks. -->
<robot name="bad">
</robot>
